"""`semcli eval`."""

from semcli.errors import NotBuiltError


def command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli eval' is not built yet")
