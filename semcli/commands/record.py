"""`semcli record`."""

from semcli.errors import NotBuiltError


def command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli record' is not built yet")
