"""Re-export of the user-facing error (defined in the lowest layer, networks/)."""
from networks.errors import UserError

__all__ = ["UserError"]
