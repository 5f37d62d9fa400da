"""The ``semcli`` command line: one typer app, thin commands, one-line errors."""

from __future__ import annotations

import sys
import traceback

import typer
from rich.console import Console

from semcli.commands import build_map, evaluate, info, record, synth, train
from semcli.errors import SemcliError

app = typer.Typer(
    name="semcli",
    help="Semantic elevation maps for legged and wheeled robots from RealSense D455 sessions.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
err_console = Console(stderr=True)


@app.callback()
def _root(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Show the full traceback on errors."),
) -> None:
    """Record RGB-D sessions, train the segmenter and build semantic elevation maps."""


app.command("record")(record.command)
app.command("train")(train.train_command)
app.command("finetune")(train.finetune_command)
app.command("eval")(evaluate.command)
app.command("build-map")(build_map.command)
app.command("synth")(synth.command)
app.command("info")(info.command)


def main() -> None:
    """Entry point: run the app, turn user errors into one line on stderr and exit status 1."""
    verbose = any(a in ("--verbose", "-v") for a in sys.argv[1:])
    try:
        app()
    except SemcliError as exc:
        if verbose:
            traceback.print_exc()
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        err_console.print("[yellow]interrupted[/]")
        sys.exit(130)
    except Exception as exc:
        if verbose:
            traceback.print_exc()
        err_console.print(
            f"[bold red]error:[/] unexpected {type(exc).__name__}: {exc} (rerun with --verbose for details)",
            highlight=False,
            soft_wrap=True,
        )
        sys.exit(1)
