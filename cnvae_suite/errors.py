"""The one error type users see: a sentence naming the bad value and what is allowed."""


class CnvaeError(Exception):
    """A user-facing error; the CLI prints its message on one line and exits with status 2."""
