"""``serve``: the gate as an HTTP/JSON service.

The service is :mod:`medvla_safety.runtime.integrations.service`.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated

import typer

from medvla_safety.outputs.cli.app import ExitCode, app, err, fail_spec

__all__ = ["is_loopback", "serve"]


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and the loopback addresses (127.0.0.0/8, ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@app.command("serve")
def serve(
    spec: Annotated[str, typer.Option(help="The spec the gate enforces (a file or an id).")],
    certificate: Annotated[
        Path, typer.Option(help="Its proof certificate (medvla-safety prove SPEC --certificate).")
    ],
    audit: Annotated[Path, typer.Option(help="The JSONL audit log this process owns.")],
    token_file: Annotated[
        Path,
        typer.Option(help="The bearer token clients must send: one line, chmod 600."),
    ],
    host: Annotated[str, typer.Option(help="The address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=1, max=65535, help="The TCP port.")] = 8321,
    allow_remote: Annotated[
        bool,
        typer.Option(
            "--allow-remote",
            help="Listen on a non-loopback address (put TLS in front: the token is plain text).",
        ),
    ] = False,
    max_body_bytes: Annotated[
        int, typer.Option(min=1, help="The largest request body accepted (bytes).")
    ] = 64 * 1024,
    deadline_s: Annotated[
        float,
        typer.Option(min=0.001, help="How long a request may take to arrive and get the gate."),
    ] = 5.0,
    audit_key_file: Annotated[
        Path | None, typer.Option(help="Sign the audit log with this key (medvla-safety audit).")
    ] = None,
    certificate_key_file: Annotated[
        Path | None, typer.Option(help="Refuse a certificate not signed with this key.")
    ] = None,
    fsync: Annotated[bool, typer.Option("--fsync", help="fsync after every record.")] = False,
) -> None:
    """Serve check, allowed, completed, reset and status over HTTP/JSON (docs/embedding.md).

    One process owns the gate and its audit log; controllers in any language ask it. Every
    request needs the bearer token; bodies over the size limit and requests past the deadline
    are refused before the gate sees them. Exit 64 for a bad option (a non-loopback host
    without --allow-remote, a token file that is empty or open to other users), 3 for a spec
    error, 1 for a certificate that does not prove the spec.
    """
    from medvla_safety.errors import (
        CertificateError,
        GateConfigError,
        MissingDependencyError,
        SpecError,
    )
    from medvla_safety.runtime.audit import read_key

    if not is_loopback(host) and not allow_remote:
        err.print(
            f"[red]refusing to listen on {host!r}: not a loopback address; the gate would be "
            "reachable from the network. Pass --allow-remote (behind TLS) if that is meant.[/]"
        )
        raise typer.Exit(ExitCode.USAGE)
    try:
        from medvla_safety.runtime.integrations.service import create_app, read_token

        token = read_token(token_file)
        try:
            import uvicorn
        except ImportError:
            raise MissingDependencyError("medvla-safety serve", "service", "uvicorn") from None
    except (GateConfigError, MissingDependencyError) as exc:
        err.print(str(exc), style="red", markup=False, highlight=False)
        raise typer.Exit(ExitCode.USAGE) from None

    from medvla_safety.runtime.gate import Gate

    try:
        gate = Gate.from_spec(
            spec,
            certificate,
            audit=audit,
            fsync=fsync,
            audit_key=None if audit_key_file is None else read_key(audit_key_file),
            certificate_key=None
            if certificate_key_file is None
            else read_key(certificate_key_file),
        )
    except SpecError as exc:
        raise fail_spec(exc) from None
    except (CertificateError, GateConfigError) as exc:
        err.print(f"certificate error: {exc}", markup=False, highlight=False)
        raise typer.Exit(ExitCode.FAILED) from None
    try:
        service = create_app(gate, token, max_body_bytes=max_body_bytes, deadline_s=deadline_s)
    except GateConfigError as exc:
        gate.close()
        err.print(str(exc), style="red", markup=False, highlight=False)
        raise typer.Exit(ExitCode.USAGE) from None
    err.print(
        f"serving {gate.spec.id} {gate.spec.version} on http://{host}:{port} "
        f"(audit {audit}; every request needs the token in {token_file})",
        markup=False,
        highlight=False,
    )
    uvicorn.run(
        service,
        host=host,
        port=port,
        log_level="warning",
        timeout_keep_alive=5,
        limit_concurrency=64,  # beyond it uvicorn answers 503
    )
