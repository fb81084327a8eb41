"""``medvla-safety certify CERT``: re-check a proof certificate with cvc5.

The command lives with the other commands (outputs), not in ``certify/``: the checker is
analysis and imports no CLI.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from medvla_safety.outputs.cli.app import ExitCode, app, write_json

__all__ = ["certify_command"]


def certify_command(
    cert: Annotated[Path, typer.Argument(help="A certificate from prove --certificate.")],
    spec: Annotated[
        str | None,
        typer.Option(
            help="The spec file or id (default: the registered spec the certificate names)."
        ),
    ] = None,
    smt2: Annotated[
        Path | None, typer.Option(help="Also write every obligation as an .smt2 file here.")
    ] = None,
    timeout_ms: Annotated[int, typer.Option(help="Limit per obligation (ms).")] = 10_000,
    key_file: Annotated[
        Path | None,
        typer.Option(help="The user's key (audit key format): the certificate must be signed."),
    ] = None,
    sign: Annotated[
        bool, typer.Option(help="Sign the certificate with --key-file once it re-checks.")
    ] = False,
    output: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Write the re-check as JSON here (certify.json)."),
    ] = None,
) -> None:
    """Re-check every PROVED verdict of CERT with a second solver (cvc5).

    The checker writes the proof obligations from the spec itself, as SMT-LIB 2, independently
    of the prover's encoding. Exit 0 when every obligation is re-checked and none is trusted;
    1 otherwise; 3 for a spec error.
    """
    from medvla_safety.analysis.certify import certify
    from medvla_safety.analysis.prove.certificate import Certificate
    from medvla_safety.errors import SpecError
    from medvla_safety.runtime.audit import read_key
    from medvla_safety.runtime.spec import load_spec

    out, err = Console(), Console(stderr=True)
    if sign and key_file is None:
        err.print("--sign needs --key-file")
        raise typer.Exit(ExitCode.USAGE)
    key = None if key_file is None else read_key(key_file)
    certificate = Certificate.read(cert, key=None if sign else key)
    try:
        loaded = load_spec(spec or certificate.spec.id)
    except SpecError as exc:
        for issue in exc.issues:
            err.print(str(issue), markup=False, highlight=False)
        raise typer.Exit(ExitCode.SPEC_ERROR) from None
    result = certify(certificate, loaded, timeout_ms=timeout_ms)
    if smt2 is not None:
        smt2.mkdir(parents=True, exist_ok=True)
        for i, a in enumerate(result.answers):
            name = f"{i:03d}-" + "".join(
                c if c.isalnum() or c in "-_" else "_" for c in a.obligation.id
            )
            (smt2 / f"{name}.smt2").write_text(
                f"; {a.obligation.id}: expect {a.obligation.expect}\n{a.obligation.script}",
                encoding="utf-8",
            )
    for a in result.failed:
        err.print(
            f"FAILED {a.obligation.id}: expected {a.obligation.expect}, cvc5 said {a.answer}",
            markup=False,
            highlight=False,
        )
    for reason in result.untrusted:
        err.print(f"TRUSTED (not re-checked) {reason}", markup=False, highlight=False)
    for verdict in result.not_proved:
        err.print(f"NOT PROVED {verdict}", markup=False, highlight=False)
    if output is not None:
        from medvla_safety.analysis.certify.artefact import CertifyArtefact

        write_json(output, CertifyArtefact.from_result(result, certificate).model_dump(mode="json"))
    colour = "green" if result.ok else "red"
    out.print(f"[{colour}]{result.summary()}[/] in {result.seconds:.2f} s ({result.solver})")
    if sign and result.ok and key is not None:
        certificate.sign(key).write(cert)
        out.print(f"signed {cert} with the key in {key_file}")
    raise typer.Exit(ExitCode.OK if result.ok else ExitCode.FAILED)


app.command("certify")(certify_command)
