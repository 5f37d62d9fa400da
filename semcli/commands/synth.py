"""`semcli synth`."""

from semcli.errors import NotBuiltError


def command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli synth' is not built yet")
