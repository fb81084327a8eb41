"""Command plugins: command groups that register themselves on the ``medvla-safety`` app.

A distribution adds commands by declaring an entry point in the ``medvla_safety.commands``
group whose object is a function taking the Typer app::

    # pyproject.toml
    [project.entry-points."medvla_safety.commands"]
    datagen = "policy.data.cli:register"

    # policy/data/cli.py
    def register(app: typer.Typer) -> None:
        app.command("datagen")(datagen_command)

Plugins load in the order of their entry-point names, after the kernel's own commands. A
plugin that fails to load is reported on stderr and skipped; the other commands still work.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable

import typer

from medvla_safety.cli.app import err

__all__ = ["COMMAND_GROUP", "register_plugins"]

COMMAND_GROUP = "medvla_safety.commands"
"""The entry-point group command plugins declare themselves in."""


def register_plugins(app: typer.Typer, group: str = COMMAND_GROUP) -> list[str]:
    """Call every plugin's ``register(app)``; the names of those that registered."""
    done: list[str] = []
    for ep in sorted(importlib.metadata.entry_points(group=group), key=lambda e: e.name):
        try:
            register: Callable[[typer.Typer], None] = ep.load()
            register(app)
        except Exception as exc:  # a broken plugin must not take the kernel's commands down
            err.print(
                f"command plugin {ep.name!r} ({ep.value}) did not load: "
                f"{type(exc).__name__}: {exc}",
                markup=False,
                highlight=False,
            )
            continue
        done.append(ep.name)
    return done
