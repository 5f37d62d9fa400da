"""User-facing errors: the CLI prints them as one line and exits 1 (no traceback unless --verbose)."""


class SemcliError(Exception):
    """A problem with the user's input or environment, phrased for the user."""


class InputError(SemcliError):
    """Bad input file, topic or value; the message names the file/topic/key."""


def first_line(exc: BaseException, limit: int = 100) -> str:
    """A library exception as a short one-line reason (torch's load errors, for one, run for a paragraph)."""
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
