"""`semcli build-map`."""

from semcli.errors import NotBuiltError


def command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli build-map' is not built yet")
