"""`semcli info`."""

from semcli.errors import NotBuiltError


def command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli info' is not built yet")
