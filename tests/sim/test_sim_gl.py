"""Offscreen OpenGL selection and renderer lifetime."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
import textwrap

import pytest

import medvla_sim as sim
from medvla_sim import _gl


def _run(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    full_env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    full_env.update(env)
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=full_env,
        timeout=120,
        check=False,
    )


def test_backend_is_chosen_before_mujoco_is_imported() -> None:
    assert sim.GL_BACKEND in {"egl", "osmesa", "glfw"}
    assert os.environ["MUJOCO_GL"].lower() == sim.GL_BACKEND


def test_egl_probe_never_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    assert isinstance(_gl.egl_available(), bool)
    # a library that cannot be loaded is "not available", not an exception
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "/nonexistent/libEGL.so.1")
    assert _gl.egl_available() is False


def test_user_choice_is_kept() -> None:
    # Load sim/medvla_sim/_gl.py on its own: importing the sim package would import mujoco (and this
    # machine has no OSMesa).
    code = f"""
        import importlib.util
        spec = importlib.util.spec_from_file_location("gl", {_gl.__file__!r})
        g = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(g)
        print(g.configure_gl())
        """
    res = _run(code, MUJOCO_GL="osmesa")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "osmesa"
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() in {"egl", "osmesa"}


def test_unclosed_plant_does_not_crash_at_exit() -> None:
    res = _run(
        """
        import medvla_sim as sim
        p = sim.ImplantationPlant(sim.EpisodeConfig(width=64, height=64))
        p.reset(seed=0)
        print("done")
        """
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().endswith("done")


def test_kernel_import_does_not_import_the_simulator() -> None:
    res = _run(
        """
        import sys
        import medvla_safety, medvla_safety.runtime.loop
        print("sim" in sys.modules, "mujoco" in sys.modules)
        """
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "False"]
