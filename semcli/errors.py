"""User-facing errors: the CLI prints them as one line and exits 1 (no traceback unless --verbose)."""


class SemcliError(Exception):
    """A problem with the user's input or environment, phrased for the user."""


class InputError(SemcliError):
    """Bad input file, topic or value; the message names the file/topic/key."""
