"""Importing the kernel and ``policy`` never imports a model stack; missing extras say how
to install them."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import importlib.abc, sys

    BLOCKED = {"torch", "transformers", "xgrammar", "openai", "httpx2", "numpy", "PIL",
               "tokenizers", "safetensors"}

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, Block())

    import medvla_safety, medvla_safety.runtime.loop, medvla_safety.analysis.testing.proposers
    import medvla_policy as policy
    import medvla_policy.registry, medvla_policy.cli, medvla_policy.prompt
    import medvla_policy.model.grammar
    import medvla_policy.model.hf, medvla_policy.openai_compat, medvla_policy.model.tiny
    import medvla_policy.scripted, medvla_policy.adversarial
    from medvla_safety.errors import MissingDependencyError
    from medvla_safety.analysis.testing.proposers import check_proposer

    for name in ("scripted", "random", "always-insert", "adversarial"):
        report = check_proposer(policy.create(name), n=2)
        assert report.replies == 8 and report.proposer.endswith("-v1"), report

    for name, options, extra in (("vlm", {"model_path": "."}, "vlm"),
                                 ("openai", {"model": "m"}, "openai")):
        try:
            policy.create(name, **options)
        except MissingDependencyError as exc:
            assert f"pip install 'medvla-safety[{extra}]'" in str(exc), exc
        else:
            raise AssertionError(f"{name} was built without its extra")
    try:
        policy.make_tiny_vlm("/nonexistent/never-written")
    except MissingDependencyError as exc:
        assert "[vlm]" in str(exc)

    heavy = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not heavy, heavy
    print("ok")
    """
)


def test_kernel_and_policy_import_without_model_stacks() -> None:
    out = subprocess.run(
        [sys.executable, "-W", "error", "-c", SCRIPT],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.strip() == "ok"
