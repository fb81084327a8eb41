"""The embedding recipes in README.md and docs/gate.md run as written, against a fake robot."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.analysis.conform import conform
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.analysis.testing import FakePlant
from medvla_safety.runtime.audit import verify_log
from medvla_safety.runtime.gate import LoggingHaltHooks
from medvla_safety.runtime.spec import Spec
from tests.conftest import triplet

ROOT = Path(__file__).resolve().parent.parent


def _block(doc: str, marker: str) -> str:
    """The python code block of ``doc`` that contains ``marker``."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / doc).read_text(encoding="utf-8"), re.S)
    found = [b for b in blocks if marker in b]
    assert len(found) == 1, f"{doc}: one python block with {marker!r}, found {len(found)}"
    return str(found[0])


class Robot:
    """The fake plant behind the recipe's robot.measure() / robot.execute()."""

    def __init__(self) -> None:
        self.plant = FakePlant()
        self.plant.reset(seed=3)
        self.executed: list[str] = []

    def measure(self) -> tuple[dict[str, object], float]:
        obs = self.plant.observe()
        return dict(obs.measured), obs.timestamp

    def execute(self, function: str) -> float:
        self.executed.append(function)
        result = self.plant.execute(function)
        assert result.finished is not None
        return result.finished


class Model:
    """Answers ADJUST_FOCUS when the gate allows it (the shown state), as a model would."""

    def __init__(self) -> None:
        self.shown: list[dict[str, Any]] = []

    def propose(self, shown: dict[str, Any], allowed: frozenset[str]) -> str:
        self.shown.append(shown)
        return triplet("ADJUST_FOCUS" if "ADJUST_FOCUS" in allowed else "E_STOP")


@pytest.fixture(scope="module")
def certified(tmp_path_factory: pytest.TempPathFactory, spec: Spec) -> Path:
    folder = tmp_path_factory.mktemp("recipe")
    Certificate.from_report(prove(spec)).write(folder / "cert.json")
    (folder / "specs").symlink_to(ROOT / "specs", target_is_directory=True)
    return folder


@pytest.mark.parametrize(
    ("doc", "marker"), [("README.md", "gate.state_for("), ("docs/gate.md", "robot.measure()")]
)
def test_the_recipe_runs_and_its_log_conforms(
    doc: str, marker: str, certified: Path, spec: Spec, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(certified)
    code = _block(doc, marker)
    robot, model = Robot(), Model()
    namespace: dict[str, Any] = {
        "robot": robot,
        "model": model,
        "my_halt_hooks": LoggingHaltHooks(),
    }
    if "Gate.from_spec" not in code:  # docs/gate.md's recipe continues the block above it
        from medvla_safety import Gate

        namespace["gate"] = Gate.from_spec(
            "specs/electrode_implantation.yaml", certificate="cert.json", audit="audit.jsonl"
        )
    exec(compile(code, f"<{doc}>", "exec"), namespace)
    namespace["gate"].close()
    decision = namespace["decision"]
    assert decision.allowed and decision.function == "ADJUST_FOCUS"
    assert robot.executed == ["ADJUST_FOCUS"] and len(model.shown) == 1
    assert verify_log(certified / "audit.jsonl").ok
    result = conform(certified / "audit.jsonl", spec)
    assert result.ok, result.divergence
    (certified / "audit.jsonl").unlink()
