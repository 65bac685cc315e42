"""The one user-facing exception type of the backend.

Every message is a sentence for a person: what is wrong, with which file, and what to do.
The CLI prints it without a traceback and exits non-zero; the server sends it as an
``error`` event with the same ``code``.
"""


class Fire3DError(Exception):
    """A problem the user can fix (bad input, missing checkpoint, ...)."""

    def __init__(self, message: str, code: str = "bad_input"):
        super().__init__(message)
        self.message = message
        self.code = code

    def __str__(self) -> str:
        return self.message


class Cancelled(Fire3DError):
    """The job was cancelled by the user (Ctrl-C or a ``cancel`` message), or by the signal ``signum``."""

    def __init__(self, message: str = "cancelled by the user", signum: int | None = None):
        super().__init__(message, code="cancelled")
        self.signum = signum
