"""`semcli train`."""

from semcli.errors import NotBuiltError


def train_command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli train' is not built yet")


def finetune_command() -> None:
    """Not built yet."""
    raise NotBuiltError("'semcli finetune' is not built yet")
