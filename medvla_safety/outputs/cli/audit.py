"""``audit verify`` checks an audit log's hash chain; ``audit repair`` cuts a torn last record."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from medvla_safety.outputs.cli.app import ExitCode, FormatOpt, app, check_format, out

__all__ = ["audit_app", "audit_repair", "audit_verify"]

audit_app = typer.Typer(
    help="Audit logs: verify the hash chain, repair a torn end.", no_args_is_help=True
)
app.add_typer(audit_app, name="audit")

LogArg = Annotated[Path, typer.Argument(help="The JSONL audit log.")]
KeyFileOpt = Annotated[
    Path | None, typer.Option(help="The log's key: check its MACs (required for a signed log).")
]


@audit_app.command("verify")
def audit_verify(
    log: LogArg,
    fmt: FormatOpt = "table",
    head: Annotated[
        str | None, typer.Option(help="A record hash kept outside the log; it must be in it.")
    ] = None,
    key_file: KeyFileOpt = None,
) -> None:
    """Verify an audit log's hash chain.

    Reports the first altered, non-canonical, forged, reordered, missing, truncated or torn
    record. Exit 0 when intact, 1 otherwise.
    """
    check_format(fmt)
    from medvla_safety.runtime.audit import read_key, verify_log

    result = verify_log(log, key=None if key_file is None else read_key(key_file), head=head)
    if fmt == "json":
        out.print_json(json.dumps(result.to_json()))
    elif result.ok:
        out.print(
            f"[green]OK[/] {log}: {result.records} records intact "
            f"({result.allowed} allowed, {result.rejected} rejected, {result.resets} resets"
            + (f", {result.repairs} repairs of a torn end" if result.repairs else "")
            + ")"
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


@audit_app.command("repair")
def audit_repair(log: LogArg, fmt: FormatOpt = "table", key_file: KeyFileOpt = None) -> None:
    """Cut a torn last record (a crash during a write) off a log, recording the cut.

    Everything before the torn record must verify; the torn bytes are replaced by a chained
    (and, with a key, signed) ``repair`` record naming their offset, length and sha256. A last
    record that verifies but lacks only its newline is kept, never cut. A log
    with any other problem is left as it is. Exit 0 when repaired or nothing was torn, 1
    otherwise.
    """
    check_format(fmt)
    from medvla_safety.errors import AuditError
    from medvla_safety.runtime.audit import read_key, repair_log

    try:
        done = repair_log(log, key=None if key_file is None else read_key(key_file))
    except AuditError as exc:
        if fmt == "json":
            out.print_json(json.dumps({"repaired": False, "error": str(exc)}))
        else:
            out.print(f"[red]NOT REPAIRED[/] {exc}")
        raise typer.Exit(ExitCode.FAILED) from None
    if fmt == "json":
        body: dict[str, object] = {"repaired": done is not None}
        if done is not None:
            body |= {
                "at": done.at,
                "cut_bytes": done.cut_bytes,
                "cut_sha256": done.cut_sha256,
                "kept_bytes": done.kept_bytes,
            }
        out.print_json(json.dumps(body))
    elif done is None:
        out.print(f"[green]OK[/] {log}: no torn record, nothing to repair")
    elif done.kept_bytes:
        out.print(
            f"[yellow]REPAIRED[/] {log}: cut nothing; the last record ({done.kept_bytes} bytes) "
            "verified and was kept, its missing newline added; a repair record says so"
        )
    else:
        out.print(
            f"[yellow]REPAIRED[/] {log}: cut {done.cut_bytes} bytes at offset {done.at} "
            f"(sha256 {done.cut_sha256}); a repair record names them"
        )
    raise typer.Exit(ExitCode.OK)
