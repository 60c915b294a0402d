"""The ``amot`` command: a click group whose subcommands live in ``amot_cli.commands``.

Subcommands are imported lazily so ``amot --help`` stays fast and ``amot export`` only
needs torch when it actually runs.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import traceback

import click

from amot_cli import __version__
from amot_cli.errors import AmotError
from amot_cli.signals import exit_code, signal_name, stop_on_signals

# command name -> (module under amot_cli.commands, attribute, one-line help)
_COMMANDS: dict[str, tuple[str, str, str]] = {
    "synth": ("synth_cmd", "synth", "Render synthetic UAV sequences with ground truth."),
    "eval": ("eval_cmd", "eval_cmd", "Evaluate tracking results against ground truth."),
    "track": ("track_cmd", "track", "Track objects in videos or image sequences."),
    "info": ("info_cmd", "info", "Show a model's metadata and the available providers."),
    "export": ("export_cmd", "export", "Export a torch checkpoint to a self-describing ONNX model."),
    "train": ("train_cmd", "train", "Train a small JDE model on UAV data sets (needs amot[export])."),
}


class _LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(
            name for name, (mod, _, _) in _COMMANDS.items()
            if importlib.util.find_spec(f"amot_cli.commands.{mod}") is not None
        )

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in _COMMANDS:
            return None
        mod, attr, _ = _COMMANDS[name]
        try:
            module = importlib.import_module(f"amot_cli.commands.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name == f"amot_cli.commands.{mod}":
                return None
            raise
        return getattr(module, attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, _COMMANDS[name][2]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="amot")
@click.option("--debug", is_flag=True, help="Show full tracebacks for errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """amot: real-time multi-object tracking for drone video (AMOT: AMC + MTC)."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def main(argv: list[str] | None = None) -> None:
    """Entry point: user errors become one line on stderr and a non-zero exit code."""
    # One BLAS thread: onnxruntime owns the cores, and a multi-threaded OpenBLAS both collapses
    # under contention (measured in benchmarks/results/association.md) and can deadlock when
    # ffmpeg is forked during a BLAS call. Set before NumPy is first imported; users may override.
    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    debug = "--debug" in (argv if argv is not None else sys.argv[1:])
    try:
        with stop_on_signals():  # SIGTERM and SIGHUP stop as cleanly as Ctrl-C
            cli.main(args=argv, prog_name="amot", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo(f"amot: interrupted ({signal_name()})", err=True)
        sys.exit(exit_code())
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except AmotError as exc:
        if debug:  # the traceback as well, but the same exit code as without --debug
            traceback.print_exc()
        click.echo(f"amot: error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo(f"amot: interrupted ({signal_name()})", err=True)
        sys.exit(exit_code())
    except OSError as exc:  # the file system said no where no check foresaw it (disk full, permissions)
        if debug:
            traceback.print_exc()
        where = f"{exc.filename}: " if exc.filename else ""
        click.echo(f"amot: error: {where}{exc.strerror or exc}", err=True)
        sys.exit(2)
