"""The policy side's commands for the ``medvla-safety`` CLI: a command plugin.

Importing this module imports typer only; the model stack loads when a command runs.
:func:`register` is this package's entry point in the ``medvla_safety.commands`` group
(``pyproject.toml``), so the kernel never imports it by name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["list_proposers_command", "make_tiny_vlm_command", "register"]


def register(app: typer.Typer) -> None:
    """Add ``make-tiny-vlm`` and ``proposers`` to the ``medvla-safety`` app.

    It also provides ``demo``'s learned step (:func:`medvla_policy.learned_demo.learned_demo`).
    """
    from medvla_safety.outputs.cli.plugins import register_demo_step

    app.command("make-tiny-vlm")(make_tiny_vlm_command)
    app.command("proposers")(list_proposers_command)
    register_demo_step("learned", _learned_demo)


def _learned_demo(*args: Any, **kwargs: Any) -> Any:
    """``demo``'s step 4b (imported when it runs: it needs the train extra)."""
    from medvla_policy.learned_demo import learned_demo

    return learned_demo(*args, **kwargs)


def make_tiny_vlm_command(
    directory: Annotated[Path, typer.Argument(help="Folder to write the tiny model into.")],
    seed: Annotated[int, typer.Option(help="Seed of the random weights.")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty folder.")] = False,
) -> None:
    """Build a tiny random-weight Qwen2.5-VL with a locally trained tokenizer.

    For tests and demos of the real loading and generation path; not a trained model.
    """
    from medvla_policy.model.tiny import make_tiny_vlm

    try:
        path = make_tiny_vlm(directory, seed=seed, overwrite=overwrite)
    except FileExistsError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=1) from None
    typer.echo(f"wrote a tiny random-weight Qwen2.5-VL to {path}")
    typer.echo(f"use it with: --policy vlm --model {path}")


def list_proposers_command() -> None:
    """List the registered proposers (built-in and from entry points)."""
    from medvla_policy.registry import aliases, available, registration

    short: dict[str, str] = {}
    for name, pid in sorted(aliases().items(), key=lambda a: (len(a[0]), a[0])):
        short.setdefault(pid, name)  # the shortest name each id has
    for pid in available():
        reg = registration(pid)
        alias = f" ({short[pid]})" if pid in short else ""
        where = "builtin" if reg.origin == "builtin" else reg.distribution or reg.origin
        target = reg.target if isinstance(reg.target, str) else repr(reg.target)
        typer.echo(f"{pid}{alias}  [{where}]  {target}")


if __name__ == "__main__":  # pragma: no cover
    typer.run(make_tiny_vlm_command)
