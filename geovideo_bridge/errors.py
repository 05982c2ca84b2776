"""The one exception type that reaches the user as a one-line message."""


class GvbError(Exception):
    """A user-facing error: bad input, bad options, a damaged file.

    ``str(err)`` is the whole message, already naming the file (``"<path>: <problem>"``).
    The CLI prints it as ``gvb: error: <message>`` and exits with status 2, without a traceback.
    """

    def __init__(self, message: str, path: object | None = None):
        self.path = None if path is None else str(path)
        super().__init__(message if path is None else f"{path}: {message}")
