"""The one user-facing error type. It lives in the lowest layer so every layer can raise it."""


class UserError(Exception):
    """Bad input (unknown name, missing file, unwritable path): the CLI prints it on one line, exit 2.

    The message names the problem and, where there are any, the valid choices.
    """
