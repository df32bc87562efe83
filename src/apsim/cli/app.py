"""The ``apsim`` command line (typer): thin commands that parse, call the library, print.

Results go to stdout (``--json`` prints one JSON document); progress, warnings and errors go
to stderr. :func:`build_app` takes the plugin manager, so tests can inject fake plugins.
"""

from __future__ import annotations

import sys
import warnings

import typer

from apsim import __version__
from apsim.cli import algos, cohort, evaluate, experiment, report, scenario, train
from apsim.plugins import PluginManager, collect_algorithms, collect_guards, collect_rewards


class Context:
    """What every command shares: the plugin manager and the registries built from it."""

    def __init__(self, pm: PluginManager):
        self.pm = pm
        self.algorithms = collect_algorithms(pm)
        self.rewards = collect_rewards(pm)
        self.guards = collect_guards(pm)

    def warn(self) -> None:
        for line in self.pm.warnings:
            print(f"warning: {line}", file=sys.stderr)


def _show_note(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings reach the user as one ``note:`` line on stderr, never with a source line."""
    print(f"note: {message}", file=sys.stderr)


def _version(value: bool) -> None:
    if value:
        print(f"apsim {__version__}")
        raise typer.Exit(0)


def build_app(pm: PluginManager) -> typer.Typer:
    """The typer application over the algorithms, rewards and guards that ``pm`` provides."""
    ctx = Context(pm)
    app = typer.Typer(
        name="apsim",
        help="Train and judge insulin-dosing agents on simulated type 1 diabetes patients.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        rich_markup_mode=None,
    )

    @app.callback()
    def root(
        version: bool = typer.Option(False, "--version", help="Print the version and exit.", callback=_version, is_eager=True),
    ) -> None:
        """apsim: an in-silico artificial-pancreas workbench (Hovorka model, deep Q-learning)."""
        warnings.showwarning = _show_note
        ctx.warn()

    algos.add_commands(app, ctx)
    scenario.add_commands(app, ctx)
    cohort.add_commands(app, ctx)
    evaluate.add_commands(app, ctx)
    train.add_commands(app, ctx)
    report.add_commands(app, ctx)
    experiment.add_commands(app, ctx)
    return app
