"""Command plugins register through the ``medvla_safety.commands`` entry-point group."""

from __future__ import annotations

import importlib.metadata
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from medvla_safety.outputs.cli import COMMAND_GROUP, ExitCode, app, register_plugins

runner = CliRunner()


class FakeEntryPoint:
    def __init__(self, name: str, target: Any) -> None:
        self.name, self.value, self._target = name, f"tests:{name}", target

    def load(self) -> Any:
        if isinstance(self._target, Exception):
            raise self._target
        return self._target


def test_the_policy_commands_come_from_the_plugin_group() -> None:
    names = {ep.name: ep.value for ep in importlib.metadata.entry_points(group=COMMAND_GROUP)}
    assert names.get("policy") == "medvla_policy.cli:register"
    r = runner.invoke(app, ["--help"])
    assert "make-tiny-vlm" in r.output and "proposers" in r.output


def test_a_plugin_adds_a_command_and_a_broken_one_is_skipped(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def register(target: typer.Typer) -> None:
        @target.command("datagen")
        def datagen(n: int = 3) -> None:
            """Generate data."""
            typer.echo(f"made {n}")

    eps = [
        FakeEntryPoint("zz-broken", ImportError("no module")),
        FakeEntryPoint("datagen", register),
    ]
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: eps)
    local = typer.Typer()

    @local.command()
    def other() -> None:
        """Keep the app a group."""

    assert register_plugins(local) == ["datagen"]
    assert "zz-broken" in capsys.readouterr().err
    r = runner.invoke(local, ["datagen", "--n", "5"])
    assert r.exit_code == ExitCode.OK and "made 5" in r.output


def test_exit_codes_are_the_documented_numbers() -> None:
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 64]
    r = runner.invoke(app, ["prove", "electrode-implantation-v1", "--format", "yaml"])
    assert r.exit_code == ExitCode.USAGE
