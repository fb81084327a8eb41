"""The assembled command line: the kernel's command groups, then the plugins' commands."""

from __future__ import annotations

import importlib
import sys

from medvla_safety.errors import CertificateError, MedVLAError, SpecError
from medvla_safety.outputs.cli.app import ExitCode, app, err
from medvla_safety.outputs.cli.plugins import register_plugins

__all__ = ["COMMAND_MODULES", "app", "main"]

COMMAND_MODULES = (
    "prove",
    "certify",
    "spec",
    "audit",
    "conform",
    "mutate",
    "fuzz",
    "simulate",
    "demo",
    "report",
    "assurance",
    "serve",
)
"""The kernel's command groups, in the order ``--help`` lists them (each module registers its
commands on ``app`` when imported)."""

for _name in COMMAND_MODULES:
    importlib.import_module(f"medvla_safety.outputs.cli.{_name}")
register_plugins(app)


def main() -> None:
    """Entry point of the ``medvla-safety`` script."""
    try:
        app()
    except SpecError as exc:
        for issue in exc.issues:
            err.print(str(issue), markup=False, highlight=False)
        sys.exit(ExitCode.SPEC_ERROR)
    except CertificateError as exc:
        err.print(f"certificate error: {exc}", markup=False, highlight=False)
        sys.exit(ExitCode.FAILED)
    except MedVLAError as exc:
        err.print(f"error: {exc}", markup=False, highlight=False)
        sys.exit(ExitCode.FAILED)
