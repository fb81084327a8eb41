"""``schema``, ``show`` and ``specs``: the spec format and the registered specs."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from medvla_safety.outputs.cli.app import SpecArg, app, load_or_exit, out

__all__ = ["schema", "show", "specs"]


@app.command()
def schema(
    output: Annotated[Path | None, typer.Option("--out", "-o", help="Write here.")] = None,
) -> None:
    """Print the JSON Schema of the spec format, for editors."""
    from medvla_safety.runtime.spec.model import SpecModel

    text = json.dumps(SpecModel.model_json_schema(), indent=2)
    if output:
        output.write_text(text + "\n", encoding="utf-8")
    else:
        sys.stdout.write(text + "\n")


@app.command()
def show(spec: SpecArg) -> None:
    """Show a spec in readable form: functions, preconditions and effects, state, constants."""
    from medvla_safety.runtime.spec.report import describe

    describe(load_or_exit(spec), out)


@app.command()
def specs() -> None:
    """List the registered spec ids."""
    from medvla_safety.runtime.spec import builtin_specs

    for sid, path in builtin_specs().items():
        out.print(f"{sid}  {path}", markup=False, highlight=False)
