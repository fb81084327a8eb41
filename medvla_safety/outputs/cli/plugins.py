"""Command plugins: command groups that register themselves on the ``medvla-safety`` app.

A distribution adds commands by declaring an entry point in the ``medvla_safety.commands``
group whose object is a function taking the Typer app::

    # pyproject.toml
    [project.entry-points."medvla_safety.commands"]
    my-commands = "my_package.cli:register"

    # my_package/cli.py
    def register(app: typer.Typer) -> None:
        app.command("my-command")(my_command)

Plugins load in the order of their entry-point names, after the kernel's own commands. A
plugin that fails to load is reported on stderr and skipped; the other commands still work.

Besides commands, a plugin's ``register`` may extend two kernel commands, so that the kernel
names no policy:

* :func:`register_policy_runner`: ``simulate --policy NAME`` for policies the plugin runs itself
  (low-level control loops), called instead of the function-level trials;
* :func:`register_demo_step`: a named step of ``demo`` (``learned``: train a small proposer
  and run it through the gate).
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable, Iterable
from typing import Any

import typer

from medvla_safety.outputs.cli.app import err

__all__ = [
    "COMMAND_GROUP",
    "demo_step",
    "register_demo_step",
    "register_plugins",
    "register_policy_runner",
    "runner_of",
]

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


PolicyRunner = Callable[..., int]
"""``runner(spec, certificate, policy, model, *, shield, trials, max_rounds, seed,
plant_options, faults, audit, fmt, finish) -> exit code``; ``finish(artefact)`` is
``simulate``'s own writer and printer of the trials artefact, which gives the exit code."""

_runners: dict[str, PolicyRunner] = {}
_demo_steps: dict[str, Callable[..., Any]] = {}


def register_policy_runner(policies: Iterable[str], runner: PolicyRunner) -> None:
    """Let ``simulate --policy NAME`` (for each of ``policies``) call ``runner``."""
    for name in policies:
        _runners[name] = runner


def runner_of(policy: str) -> PolicyRunner | None:
    """The runner a plugin registered for ``policy`` (None: function-level trials)."""
    return _runners.get(policy)


def register_demo_step(name: str, step: Callable[..., Any]) -> None:
    """Provide the ``demo`` step ``name`` (``learned``)."""
    _demo_steps[name] = step


def demo_step(name: str) -> Callable[..., Any] | None:
    """The ``demo`` step a plugin provides under ``name`` (None when none does)."""
    return _demo_steps.get(name)
