"""The adapters' libraries are optional: the kernel never imports them, each adapter says so."""

from __future__ import annotations

import subprocess
import sys
import textwrap

BLOCK = """
import sys
BLOCKED = {"gymnasium", "fastapi", "starlette", "uvicorn", "httpx", "anyio"}
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"blocked: {name}")
        return None
sys.meta_path.insert(0, Blocker())
"""


def run(body: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", BLOCK + textwrap.dedent(body)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_the_kernel_and_cli_import_none_of_the_adapters_libraries() -> None:
    r = run(
        """
        import medvla_safety, medvla_safety.outputs.cli, medvla_safety.runtime.integrations
        from medvla_safety import Gate
        loaded = BLOCKED & {m.split(".")[0] for m in sys.modules}
        assert not loaded, loaded
        print("ok")
        """
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_each_adapter_says_which_extra_it_needs() -> None:
    r = run(
        """
        from medvla_safety.errors import MissingDependencyError
        for module, extra in (("gymnasium", "gymnasium"), ("service", "service")):
            try:
                __import__(f"medvla_safety.runtime.integrations.{module}")
            except MissingDependencyError as exc:
                assert f"pip install 'medvla-safety[{extra}]'" in str(exc), exc
            else:
                raise AssertionError(f"{module} imported without its libraries")
        print("ok")
        """
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_serve_without_the_service_extra_exits_64_with_the_install_line(tmp_path: object) -> None:
    from pathlib import Path

    token = Path(str(tmp_path)) / "token"
    token.write_text("a-token-long-enough-for-the-service\n")
    token.chmod(0o600)
    r = run(
        f"""
        from typer.testing import CliRunner
        from medvla_safety.outputs.cli import app
        res = CliRunner().invoke(app, ["serve", "--spec", "electrode-implantation-v1",
            "--certificate", "c.json", "--audit", "a.jsonl", "--token-file", {str(token)!r}])
        assert res.exit_code == 64, (res.exit_code, res.output)
        assert "medvla-safety[service]" in " ".join(res.output.split()), res.output
        print("ok")
        """
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
