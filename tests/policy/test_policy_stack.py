"""The model stack loads next to MuJoCo's Mesa renderer (see medvla_policy.model.stack)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-W", "error", "-c", textwrap.dedent(code)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_prepare_keeps_triton_out_when_llvm_is_loaded() -> None:
    out = _run("""
        import sys
        import medvla_policy.model.stack as stack
        stack.system_llvm_loaded = lambda: True
        assert stack.prepare() is True
        assert sys.modules["triton"] is None
        assert stack.prepare() is True  # idempotent
        print("ok")
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_prepare_does_nothing_without_llvm() -> None:
    out = _run("""
        import sys
        import medvla_policy.model.stack as stack
        stack.system_llvm_loaded = lambda: False
        assert stack.prepare() is False and "triton" not in sys.modules
        print("ok")
    """)
    assert out.returncode == 0, out.stderr


def test_vlm_proposer_after_the_simulator(tiny_vlm) -> None:
    """Import the simulator first (Mesa's LLVM), then build and run the VLM proposer."""
    if importlib.util.find_spec("mujoco") is None or not (ROOT / "sim" / "medvla_sim").is_dir():
        pytest.skip("the simulator is not installed here")
    out = _run(f"""
        import medvla_sim as sim
        from medvla_safety.runtime.loop import ProposerInput
        from medvla_safety.runtime.spec import load_spec
        from medvla_policy.model.hf import HFVisionLanguageProposer

        plant = sim.ImplantationPlant(sim.EpisodeConfig(width=64, height=64))
        obs = plant.reset(seed=0)
        spec = load_spec("electrode-implantation-v1")
        p = HFVisionLanguageProposer(model_path={str(tiny_vlm)!r}, think_max_chars=8,
                                     answer_max_chars=8)
        state = spec.example_state()
        reply = p.propose(ProposerInput(0, obs.images, "go", state, spec.allowed(state),
                                        spec.function_names, spec.id))
        assert reply.function in spec.allowed(state), reply
        plant.close()
        print("ok")
    """)
    assert out.returncode == 0, f"rc={out.returncode}\\n{out.stdout}\\n{out.stderr[-3000:]}"
    assert out.stdout.strip().endswith("ok")
