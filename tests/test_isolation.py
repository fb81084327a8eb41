"""The kernel imports nothing heavy, and the gate runs without a solver."""

from __future__ import annotations

import subprocess
import sys
import textwrap

BLOCK = """
import sys
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"blocked heavy import: {name}")
        return None
sys.meta_path.insert(0, Blocker())
"""


def run(blocked: set[str], body: str) -> subprocess.CompletedProcess[str]:
    code = f"BLOCKED = {sorted(blocked)!r}\n" + BLOCK + textwrap.dedent(body)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )


def test_kernel_imports_without_heavy_packages() -> None:
    r = run(
        {
            "mujoco",
            "torch",
            "transformers",
            "xgrammar",
            "openai",
            "ray",
            "gymnasium",
            "sim",
            "policy",
            "medvla_sim",
            "medvla_policy",
            "matplotlib",
            "weasyprint",
        },
        """
        import medvla_safety
        from medvla_safety import Gate, load_spec
        from medvla_safety.analysis.prove import prove
        import medvla_safety.outputs.cli, medvla_safety.runtime.loop, medvla_safety.runtime.audit
        report = prove(load_spec("electrode-implantation-v1"))
        assert report.exit_code == 0
        heavy = {"mujoco", "torch", "transformers", "gymnasium"} & set(sys.modules)
        assert not heavy, heavy
        print("ok")
    """,
    )
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout


def test_gate_runs_without_z3() -> None:
    r = run(
        {"z3", "mujoco", "torch", "transformers"},
        """
        import time
        from medvla_safety import Gate
        gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
        state = {**gate.spec.example_state(), "timestamp": time.time()}
        d = gate.check(state, "<think>t</think><answer>a</answer><function>E_STOP</function>")
        assert d.allowed, d.reasons
        assert "z3" not in sys.modules
        print("ok")
    """,
    )
    assert r.returncode == 0, r.stderr


def test_a_certified_gate_runs_without_z3(tmp_path: object) -> None:
    from pathlib import Path

    from medvla_safety.analysis.prove import prove
    from medvla_safety.analysis.prove.certificate import Certificate
    from medvla_safety.runtime.spec import load_spec

    cert = Path(str(tmp_path)) / "cert.json"
    Certificate.from_report(prove(load_spec("electrode-implantation-v1"))).write(cert)
    r = run(
        {"z3"},
        f"""
        import time
        from medvla_safety import Gate
        gate = Gate.from_spec("electrode-implantation-v1", {str(cert)!r})
        assert gate.verified
        state = {{**gate.spec.example_state(), "timestamp": time.time()}}
        d = gate.check(state, "<think>t</think><answer>a</answer><function>E_STOP</function>")
        assert d.allowed and d.certificate_sha256
        assert "z3" not in sys.modules
        print("ok")
    """,
    )
    assert r.returncode == 0, r.stderr
