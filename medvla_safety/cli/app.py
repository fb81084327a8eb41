"""The ``medvla-safety`` Typer app, its exit codes and what every command group shares.

Command groups live in sibling modules (``prove``, ``spec``, ``audit``, ``conform``, ``mutate``,
``fuzz``, ``simulate``, ``report``, ``demo``) and register on :data:`app` when imported; third-party
command groups register through the ``medvla_safety.commands`` entry-point group
(:mod:`medvla_safety.cli.plugins`).
"""

from __future__ import annotations

import json
from enum import IntEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from medvla_safety.errors import MedVLAError, SpecError

__all__ = [
    "ExecutorOpt",
    "ExitCode",
    "FormatOpt",
    "ModelOpt",
    "OptionsOpt",
    "PolicyOpt",
    "SpecArg",
    "app",
    "check_format",
    "check_policy",
    "err",
    "fail_spec",
    "load_or_exit",
    "make_executor_or_exit",
    "out",
    "parse_options",
    "progress_bar",
    "write_json",
]


class ExitCode(IntEnum):
    """What the command line's exit status means (the same for every command)."""

    OK = 0
    """Everything checked out (all proved, log intact, case reproduced, …)."""
    FAILED = 1
    """A check failed: a property refuted, the gate failed, a log broken, a case not
    reproduced, a score below its minimum, or an error."""
    UNKNOWN = 2
    """A proof is UNKNOWN (and none refuted): never reported as proved."""
    SPEC_ERROR = 3
    """The spec (or a property id named on the command line) is invalid."""
    USAGE = 64
    """A bad option value (a format, a budget, a fault, an option pair, a policy)."""


app = typer.Typer(
    name="medvla-safety",
    help="A formal-verification-first safety kernel for VLM-driven medical robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

out = Console()
err = Console(stderr=True)

SpecArg = Annotated[
    str, typer.Argument(help="A spec file or a registered spec id.", metavar="SPEC")
]
FormatOpt = Annotated[str, typer.Option("--format", "-f", help="table or json.")]
ExecutorOpt = Annotated[str, typer.Option("--executor", help="serial, local or ray.")]
PolicyOpt = Annotated[str, typer.Option("--policy", help="Proposer id or alias.")]
OptionsOpt = Annotated[
    list[str] | None, typer.Option("--option", help="Proposer option key=value (repeatable).")
]
ModelOpt = Annotated[
    Path | None,
    typer.Option(help="Model folder for --policy vlm (same as --option model_path=PATH)."),
]


def fail_spec(exc: SpecError) -> typer.Exit:
    """Print every problem of a spec error; the exit to raise (code 3)."""
    err.print(f"[bold red]spec error[/] ({len(exc.issues)} problem(s)):")
    for issue in exc.issues:
        err.print(f"  {issue}", markup=False, highlight=False)
    return typer.Exit(ExitCode.SPEC_ERROR)


def load_or_exit(spec: str) -> Any:
    """The loaded spec, or exit 3 with every problem listed."""
    from medvla_safety.spec import load_spec

    try:
        return load_spec(spec)
    except SpecError as exc:
        raise fail_spec(exc) from None


def check_format(fmt: str) -> None:
    """Exit 64 unless ``fmt`` is ``table`` or ``json``."""
    if fmt not in ("table", "json"):
        err.print(f"[red]--format must be 'table' or 'json', not {fmt!r}[/]")
        raise typer.Exit(ExitCode.USAGE)


def make_executor_or_exit(kind: str, jobs: int | None, address: str | None) -> Any:
    """The executor of that kind, or exit 64 with the reason."""
    from medvla_safety.executor import make_executor

    try:
        return make_executor(kind, jobs=jobs, address=address)
    except (ValueError, MedVLAError) as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(ExitCode.USAGE) from None


def parse_options(pairs: list[str] | None, model: Path | None = None) -> dict[str, Any]:
    """``key=value`` pairs; values parsed as JSON when they can be (numbers, true, null)."""
    found: dict[str, Any] = {} if model is None else {"model_path": str(model)}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            err.print(f"[red]options are key=value, not {pair!r}[/]")
            raise typer.Exit(ExitCode.USAGE)
        try:
            found[key] = json.loads(value)
        except ValueError:
            found[key] = value
    return found


def check_policy(policy: str, options: dict[str, Any]) -> None:
    """Exit 64 with a clear message unless the policy can be built with these options."""
    from medvla_safety.plugins import create_proposer

    try:
        create_proposer(policy, **options).close()
    except Exception as exc:  # an unknown policy, a bad option, a model that will not load
        err.print(f"[red]cannot create policy {policy!r}: {exc}[/]")
        raise typer.Exit(ExitCode.USAGE) from None


def progress_bar(*extra: Any, disable: bool, transient: bool = True) -> Any:
    """The CLI's progress bar on stderr: description, bar, done/total, elapsed (then ``extra``).

    Every long command uses it, so they all look alike; ``disable`` for ``--format json``.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        *extra,
        console=err,
        transient=transient,
        disable=disable,
    )


def write_json(path: Path, data: Any) -> None:
    """Write an artefact as indented JSON (its folder is created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=str) + "\n", encoding="utf-8")
