"""``certify``: re-check a proof certificate with cvc5 (the command is in ``certify/cli.py``)."""

from __future__ import annotations

from medvla_safety.certify.cli import certify_command
from medvla_safety.cli.app import app

__all__ = ["certify_command"]

app.command("certify")(certify_command)
