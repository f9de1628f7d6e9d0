"""Planners in another process: the bridge's client (`remote://HOST:PORT`), the wire format, a Python server."""
