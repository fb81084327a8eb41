"""The ``medvla-safety`` Typer app, its exit codes and what every command group shares.

Command groups live in sibling modules (``prove``, ``spec``, ``audit``, ``conform``, ``mutate``,
``fuzz``, ``simulate``, ``report``, ``demo``) and register on :data:`app` when imported; third-party
command groups register through the ``medvla_safety.commands`` entry-point group
(:mod:`medvla_safety.outputs.cli.plugins`).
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
    "plant_or_exit",
    "progress_bar",
    "require_spec",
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
    from medvla_safety.runtime.spec import load_spec

    try:
        return load_spec(spec)
    except SpecError as exc:
        raise fail_spec(exc) from None


def require_spec(spec: str | None, command: str) -> Any:
    """The loaded spec; without one, exit 64 saying how to pass it (no command assumes a task)."""
    if spec is None:
        err.print(
            f"{command} needs a spec: --spec FILE (a spec YAML) or --spec ID (a registered "
            "spec; `medvla-safety specs` lists them)",
            style="red",
            markup=False,
            highlight=False,
        )
        raise typer.Exit(ExitCode.USAGE)
    return load_or_exit(spec)


def plant_or_exit(kind: str, options: dict[str, Any], spec: Any, faults: Any = ()) -> Any:
    """The plant factory for ``spec`` (and ``faults``), or exit 64 with the reason.

    A plant written for another task, an unknown kind or option, or a fault the plant cannot
    inject (the spec's ``task.faults`` name them) is a usage error.
    """
    from medvla_safety.analysis.plugins import plant_factory
    from medvla_safety.errors import did_you_mean

    try:
        factory = plant_factory(kind, options, spec=spec)
        known = set(getattr(factory, "affects", {}))
        for f in faults:
            if f.kind not in known:
                hint = did_you_mean(f.kind, known) or f"known: {', '.join(sorted(known)) or 'none'}"
                raise MedVLAError(f"plant {kind!r} has no fault {f.kind!r} ({hint})")
    except MedVLAError as exc:
        err.print(str(exc), style="red", markup=False, highlight=False)
        raise typer.Exit(ExitCode.USAGE) from None
    return factory


def check_format(fmt: str) -> None:
    """Exit 64 unless ``fmt`` is ``table`` or ``json``."""
    if fmt not in ("table", "json"):
        err.print(f"[red]--format must be 'table' or 'json', not {fmt!r}[/]")
        raise typer.Exit(ExitCode.USAGE)


def make_executor_or_exit(kind: str, jobs: int | None, address: str | None) -> Any:
    """The executor of that kind, or exit 64 with the reason."""
    from medvla_safety.analysis.executor import make_executor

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


def check_policy(policy: str, options: dict[str, Any], spec: Any = None) -> None:
    """Exit 64 with a clear message unless the policy can be built with these options.

    With ``spec``, a policy written for another task (its ``serves`` lacks the spec) is
    refused too.
    """
    from medvla_safety.analysis.plugins import check_serves, create_proposer

    try:
        made = create_proposer(policy, **options)
        try:
            check_serves(made, spec, policy)
        finally:
            made.close()
    except Exception as exc:  # an unknown policy, a bad option, a model that will not load
        err.print(
            f"cannot create policy {policy!r}: {exc}", style="red", markup=False, highlight=False
        )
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
