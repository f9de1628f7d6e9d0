"""The one user-facing error type, and the one warning line. They live in the lowest layer so every layer can
use them."""


class UserError(Exception):
    """Bad input (unknown name, missing file, unwritable path): the CLI prints it on one line, exit 2.

    The message names the problem and, where there are any, the valid choices.
    """


def warn(message: str) -> None:
    """One `sumo-bridge: warning: ...` line on stderr: something worth telling, not worth failing for (a cache
    entry rebuilt, a value clamped)."""
    import sys  # noqa: PLC0415

    print(f"sumo-bridge: warning: {message}", file=sys.stderr)
