"""``conform LOG --spec SPEC``: is the run an audit log records a path of the proved system?"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from medvla_safety.outputs.cli.app import (
    ExitCode,
    FormatOpt,
    app,
    check_format,
    err,
    load_or_exit,
    out,
)

__all__ = ["conform_command"]


@app.command("conform")
def conform_command(
    log: Annotated[Path, typer.Argument(help="The JSONL audit log.")],
    spec: Annotated[
        str | None,
        typer.Option(
            "--spec",
            help="The spec the log was made under (a file or a registered id); default: the "
            "registered spec the log names.",
        ),
    ] = None,
    fmt: FormatOpt = "table",
) -> None:
    """Check that a logged run is a path of the proved system (trace validation).

    Every allowed function's guard held in the logged state, the next logged controlled
    values are its effect, observed changes obey the environment rules, times respect the
    spec's time section, rejections run the halt protocol, a latch holds until a reset, and
    resets apply the declared operator action. Exit 0 when the log conforms, 1 with the first
    divergent record, 64 for an unreadable or broken log or one made under another spec.
    """
    check_format(fmt)
    from medvla_safety.analysis.conform import conform
    from medvla_safety.errors import ConformError

    if spec is None:
        spec = _named_spec(log)
    loaded = load_or_exit(spec)
    try:
        result = conform(log, loaded)
    except ConformError as exc:
        err.print(f"[red]cannot check[/] {exc}", highlight=False)
        raise typer.Exit(ExitCode.USAGE) from None
    if fmt == "json":
        out.print_json(json.dumps(result.model_dump(mode="json")))
    elif result.ok:
        out.print(
            f"[green]CONFORMS[/] {log}: {result.records} records, {result.allowed} allowed "
            f"decisions of {result.decisions}, {result.resets} resets, "
            f"{result.continuations} continuations are steps of {result.spec_id}",
            highlight=False,
        )
    else:
        d = result.divergence
        assert d is not None
        out.print(f"[red]DIVERGES[/] {log} at {d}", highlight=False)
    for note in result.unchecked:
        out.print(f"[yellow]not checked[/]: {note}", highlight=False)
    raise typer.Exit(ExitCode.OK if result.ok else ExitCode.FAILED)


def _named_spec(log: Path) -> str:
    """The spec id the log's first record names, or exit 64."""
    from medvla_safety.runtime.audit.log import parse_record

    try:
        with log.open("rb") as fh:
            first = fh.readline(1 << 20).rstrip(b"\n")
    except OSError as exc:
        err.print(f"[red]cannot read the audit log {log}: {exc}[/]", highlight=False)
        raise typer.Exit(ExitCode.USAGE) from None
    rec = parse_record(first)
    named = rec.get("spec") if isinstance(rec, dict) else None
    if not isinstance(named, dict) or not isinstance(named.get("id"), str):
        err.print(f"[red]{log} names no spec in its first record: pass --spec SPEC[/]")
        raise typer.Exit(ExitCode.USAGE)
    return str(named["id"])
