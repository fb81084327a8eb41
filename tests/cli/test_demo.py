"""``demo``'s options that are refused before any step runs."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

runner = CliRunner()


def test_demo_refuses_fewer_than_one_thread_before_writing_anything(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = runner.invoke(app, ["demo", "--out", str(out), "--threads", "0"])
    assert r.exit_code == 2, r.output
    assert "--threads" in r.output
    assert not out.exists()
