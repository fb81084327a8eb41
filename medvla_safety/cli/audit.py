"""``audit verify``: check an audit log's hash chain."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from medvla_safety.cli.app import ExitCode, FormatOpt, app, check_format, out

__all__ = ["audit_app", "audit_verify"]

audit_app = typer.Typer(help="Audit logs: verify the hash chain.", no_args_is_help=True)
app.add_typer(audit_app, name="audit")


@audit_app.command("verify")
def audit_verify(
    log: Annotated[Path, typer.Argument(help="The JSONL audit log.")],
    fmt: FormatOpt = "table",
    head: Annotated[
        str | None, typer.Option(help="A record hash kept outside the log; it must be in it.")
    ] = None,
    key_file: Annotated[
        Path | None, typer.Option(help="The log's key: check its MACs and closing checkpoint.")
    ] = None,
) -> None:
    """Verify an audit log's hash chain.

    Reports the first altered, non-canonical, forged, reordered, missing, truncated or torn
    record. Exit 0 when intact, 1 otherwise.
    """
    check_format(fmt)
    from medvla_safety.audit import read_key, verify_log

    result = verify_log(log, key=None if key_file is None else read_key(key_file), head=head)
    if fmt == "json":
        out.print_json(json.dumps(result.to_json()))
    elif result.ok:
        out.print(
            f"[green]OK[/] {log}: {result.records} records intact "
            f"({result.allowed} allowed, {result.rejected} rejected, {result.resets} resets)"
        )
    else:
        p = result.problem
        assert p is not None
        out.print(
            f"[red]BROKEN[/] {log}: {p.kind} record at line {p.line}"
            + (f" (seq {p.sequence})" if p.sequence is not None else "")
            + f": {p.message}; {result.records} records before it are intact"
        )
    raise typer.Exit(ExitCode.OK if result.ok else ExitCode.FAILED)
