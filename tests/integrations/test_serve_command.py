"""``medvla-safety serve`` refuses what would expose the gate, before it starts a server."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.errors import GateConfigError
from medvla_safety.outputs.cli import app
from medvla_safety.outputs.cli.serve import is_loopback
from medvla_safety.runtime.integrations.service import read_token

runner = CliRunner()
TOKEN = "a-token-long-enough-for-the-service"


def token_file(tmp_path: Path, text: str = TOKEN + "\n", mode: int = 0o600) -> Path:
    path = tmp_path / "token"
    path.write_text(text)
    path.chmod(mode)
    return path


def serve(tmp_path: Path, token: Path, *extra: str) -> tuple[int, str]:
    result = runner.invoke(
        app,
        [
            "serve",
            "--spec",
            "electrode-implantation-v1",
            "--certificate",
            str(tmp_path / "cert.json"),
            "--audit",
            str(tmp_path / "audit.jsonl"),
            "--token-file",
            str(token),
            *extra,
        ],
    )
    return result.exit_code, result.output


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "example.org"])
def test_a_host_off_the_loopback_needs_an_explicit_flag(tmp_path: Path, host: str) -> None:
    code, output = serve(tmp_path, token_file(tmp_path), "--host", host)
    assert code == 64
    assert "--allow-remote" in output
    assert not (tmp_path / "audit.jsonl").exists()


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost"])
def test_loopback_hosts(host: str) -> None:
    assert is_loopback(host)


@pytest.mark.parametrize(
    ("text", "mode", "says"),
    [
        (TOKEN, 0o644, "chmod 600"),
        (TOKEN, 0o602, "chmod 600"),
        ("", 0o600, "empty"),
        ("  \n", 0o600, "empty"),
        ("short", 0o600, "at least 16"),
        ("two words of a token", 0o600, "one word"),
    ],
    ids=["world-readable", "world-writable", "empty", "blank", "short", "spaces"],
)
def test_a_token_file_that_is_open_or_empty_is_refused(
    tmp_path: Path, text: str, mode: int, says: str
) -> None:
    path = token_file(tmp_path, text, mode)
    with pytest.raises(GateConfigError, match=says):
        read_token(path)
    code, output = serve(tmp_path, path)
    assert code == 64 and says in " ".join(output.split())
    assert not (tmp_path / "audit.jsonl").exists()


def test_a_missing_token_file_is_refused(tmp_path: Path) -> None:
    code, output = serve(tmp_path, tmp_path / "nope")
    assert code == 64 and "cannot read" in output


def test_a_token_is_read_without_its_newline(tmp_path: Path) -> None:
    assert read_token(token_file(tmp_path)) == TOKEN


def test_a_missing_certificate_is_a_failure_not_a_server(tmp_path: Path) -> None:
    code, output = serve(tmp_path, token_file(tmp_path))
    assert code == 1 and "certificate" in output
