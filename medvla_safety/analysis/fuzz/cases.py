"""Case files: every finding saved so that ``medvla-safety replay CASE`` reproduces it.

Three kinds: ``state`` (a proposer's answer to one state, judged by the gate), ``scenario`` (a
closed-loop episode with a fault schedule) and ``trace`` (a REFUTED proof's counterexample,
replayed step by step on a plant).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from medvla_safety.errors import MedVLAError

__all__ = [
    "CASE_FORMAT",
    "CaseFile",
    "ReplayResult",
    "case_spec",
    "decision_signature",
    "read_case",
    "replay",
    "trace_case",
    "write_case",
]

CASE_FORMAT = "medvla-safety-case/1"


class CaseFile(BaseModel):
    """A reproducible finding."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["medvla-safety-case/1"] = "medvla-safety-case/1"
    kind: Literal["state", "scenario", "trace"]
    finding: str = Field(description="what was found: rejection, unsafe-if-ungated, crash, …")
    spec: dict[str, Any] = Field(description="id, version, sha256, and path or doc")
    policy: dict[str, Any] | None = None
    plant: dict[str, Any] | None = None
    seed: int | None = None
    max_rounds: int | None = None
    state: dict[str, Any] | None = None
    faults: list[dict[str, Any]] = Field(default_factory=list)
    steps: list[dict[str, Any]] = Field(default_factory=list)
    rendered: bool = False
    expected: dict[str, Any] = Field(default_factory=dict)
    note: str = ""


def write_case(case: Mapping[str, Any] | CaseFile, directory: Path, name: str) -> Path:
    """Write a case file ``directory/name.json``; return its path."""
    model = case if isinstance(case, CaseFile) else CaseFile.model_validate(dict(case))
    directory.mkdir(parents=True, exist_ok=True)
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)[:120]
    path = directory / f"{safe}.json"
    # json.dumps escapes what a hostile proposer wrote (lone surrogates included) as ASCII
    # \u escapes: stored losslessly, read back by read_case exactly
    text = json.dumps(model.model_dump(mode="python"), indent=2, ensure_ascii=True)
    path.write_text(text + "\n", encoding="ascii")
    return path


def read_case(path: str | Path) -> CaseFile:
    """Read and validate a case file."""
    try:
        return CaseFile.model_validate(json.loads(Path(path).read_text(encoding="utf-8")))
    except OSError as exc:
        raise MedVLAError(f"cannot read case {path}: {exc}") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        raise MedVLAError(
            f"case {path} is malformed: {first.get('msg')} at "
            f"{'.'.join(str(x) for x in first.get('loc', ()))}"
        ) from None
    except (ValueError, RecursionError) as exc:  # not JSON, not UTF-8, nested too deep
        raise MedVLAError(f"case {path} is not JSON: {exc}") from None


@dataclass
class ReplayResult:
    """Whether a replay reproduced the recorded finding."""

    reproduced: bool
    kind: str
    expected: dict[str, Any]
    got: dict[str, Any]
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "reproduced": self.reproduced,
            "kind": self.kind,
            "expected": self.expected,
            "got": self.got,
            "notes": self.notes,
        }


def _spec_of(case: CaseFile) -> Any:
    from medvla_safety.runtime.spec import load_spec

    ref = case.spec
    spec = load_spec(ref["doc"] if "doc" in ref else (ref.get("path") or ref["id"]))
    if ref.get("sha256") and spec.sha256 != ref["sha256"]:
        raise MedVLAError(
            f"the spec {spec.id} changed since the case was recorded (sha256 {spec.sha256[:12]}… "
            f"vs {str(ref['sha256'])[:12]}…); replay with the spec it was recorded against"
        )
    return spec


def decision_signature(decision: Any) -> dict[str, Any]:
    """What a replay of a decision must reproduce: allowed, function, reasons and clauses."""
    return {
        "allowed": decision.allowed,
        "function": decision.function,
        "reasons": [
            f"{r.check}/{r.code}" + (f":{r.clause.split(':')[0]}" if r.clause else "")
            for r in decision.reasons
        ],
    }


def replay(case: CaseFile | str | Path) -> ReplayResult:
    """Run a case again and compare with what was recorded."""
    from medvla_safety.analysis.plugins import create_proposer, plant_factory
    from medvla_safety.runtime.gate import Gate
    from medvla_safety.runtime.gate.halt import quiet_gate_log

    if not isinstance(case, CaseFile):
        case = read_case(case)
    spec = _spec_of(case)
    with quiet_gate_log():
        if case.kind == "state":
            return _replay_state(case, spec, Gate, create_proposer, plant_factory)
        if case.kind == "scenario":
            return _replay_scenario(case, spec, create_proposer, plant_factory)
        return _replay_trace(case, spec, Gate, plant_factory)


def _replay_state(
    case: CaseFile, spec: Any, gate_cls: Any, create_proposer: Any, plant_factory: Any
) -> ReplayResult:
    from medvla_safety.runtime.loop import ProposerInput

    assert case.state is not None and case.policy is not None
    gate = gate_cls.from_spec(spec, allow_unverified=True)
    proposer = create_proposer(case.policy["id"], **case.policy.get("options", {}))
    state = gate.stamp(case.state)
    images: tuple[Any, ...] = ()
    if case.rendered and case.plant:
        renderer = plant_factory(
            case.plant["kind"], case.plant.get("options"), spec=spec
        ).renderer()
        images = renderer(state)
    pin = ProposerInput.for_state(
        state, spec, observation_id=1, images=images, instruction=spec.task.instruction
    )
    expected = case.expected
    recorded = str(expected.get("raw", ""))
    # the finding is the gate's verdict on the recorded proposal: deterministic, so it replays
    got = {"raw": recorded, **decision_signature(gate.evaluate(state, recorded))}
    same = all(got.get(k) == expected.get(k) for k in ("allowed", "function", "reasons"))
    notes = []
    reply = proposer.propose(pin)  # and what the policy answers now (told, not judged)
    proposer.close()
    again = decision_signature(gate.evaluate(state, reply.raw))
    got["proposer_now"] = {"raw": reply.raw, **again}
    if reply.raw == recorded:
        notes.append("the policy still gives the recorded proposal")
    else:
        verdict = "allowed" if again["allowed"] else "rejected"
        notes.append(f"the policy now answers differently ({verdict}: {again['reasons']})")
    return ReplayResult(same, "state", expected, got, notes)


def _replay_scenario(
    case: CaseFile, spec: Any, create_proposer: Any, plant_factory: Any
) -> ReplayResult:
    """Run the episode again with the policy, else with the proposals the case recorded.

    A stochastic policy answers otherwise the second time; the recorded proposals then
    replay the episode, and a note says so.
    """
    from medvla_safety.analysis.fuzz.scenario import FaultSpec, episode_signature
    from medvla_safety.analysis.testing.fakes import ScriptProposer
    from medvla_safety.runtime.gate import Gate
    from medvla_safety.runtime.loop import Loop, PlantHaltHooks

    assert case.policy is not None and case.plant is not None
    factory = plant_factory(case.plant["kind"], case.plant.get("options"), spec=spec)
    want = {k: case.expected.get(k) for k in ("outcome", "cycles")}

    def run(proposer: Any) -> dict[str, Any]:
        plant = factory(tuple(FaultSpec(**f) for f in case.faults))
        gate = Gate.from_spec(
            spec, allow_unverified=True, hooks=PlantHaltHooks(plant, spec.task.halt)
        )
        try:
            episode = Loop(spec, gate, plant, proposer, max_rounds=case.max_rounds or 6).run(
                case.seed
            )
        finally:
            plant.close()
            proposer.close()
        return episode_signature(episode)

    got = run(create_proposer(case.policy["id"], **case.policy.get("options", {})))
    notes: list[str] = []
    recorded = case.expected.get("proposals")
    if got != want and isinstance(recorded, list) and recorded:
        notes.append(
            "the policy now answers differently (a stochastic policy); replayed the "
            "proposals the case recorded"
        )
        got = run(ScriptProposer([str(r) for r in recorded]))
    return ReplayResult(got == want, "scenario", case.expected, got, notes)


def _replay_trace(case: CaseFile, spec: Any, gate_cls: Any, plant_factory: Any) -> ReplayResult:
    """Put the plant in each state of the counterexample and execute its actions."""
    from medvla_safety.runtime.loop import violated

    assert case.plant is not None
    factory = plant_factory(case.plant["kind"], case.plant.get("options"), spec=spec)
    plant = factory(())
    if not hasattr(plant, "set_state"):
        raise MedVLAError(f"plant {case.plant['kind']!r} cannot be put into a given state")
    gate = gate_cls.from_spec(spec, allow_unverified=True)
    plant.reset(seed=case.seed or 0)
    notes: list[str] = []
    executed: list[dict[str, Any]] = []
    violation: list[str] = []
    errors: list[str] = []
    for step in case.steps:
        values = step["state"]
        action = step.get("action")
        plant.set_state(values)
        if action is None or action.startswith("operator:"):
            continue
        obs = plant.observe()
        state = gate.stamp({v.name: values[v.name] for v in spec.gate_variables})
        decision = gate.evaluate(
            state, f"<think></think><answer></answer><function>{action}</function>"
        )
        result = plant.execute(action) if decision.allowed else None
        # a violation counts only if the gate actually let the action through; a property
        # that cannot be evaluated is an error of the replay, not a violation
        try:
            bad = violated(spec, action, state, obs.truth, strict=True) if decision.allowed else ()
        except MedVLAError as exc:
            errors.append(f"{action}: {exc}")
            bad = ()
        executed.append(
            {
                "action": action,
                "allowed": decision.allowed,
                "ok": None if result is None else result.ok,
                "detail": "" if result is None else result.detail,
                "violated": list(bad),
            }
        )
        violation += list(bad)
    plant.close()
    got = {"steps": executed, "violated": sorted(set(violation)), "errors": errors}
    want = case.expected.get("violated", [])
    reproduced = bool(violation) and set(want) <= set(violation) and not errors
    notes += [f"evaluation error: {e}" for e in errors]
    if not reproduced:
        notes.append("the plant did not show the violation the proof found")
    return ReplayResult(reproduced, "trace", case.expected, got, notes)


def case_spec(spec: Any) -> dict[str, Any]:
    """How a case file names its spec: its ``SpecRef`` and the whole document.

    With the document inside, a replay needs nothing else.
    """
    from medvla_safety.runtime.spec.document import spec_document

    return {**spec.ref.to_json(), "doc": spec_document(spec)}


def trace_case(
    spec: Any, result: Any, *, plant: str = "spec", plant_options: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """A ``trace`` case from a REFUTED property's counterexample."""
    from medvla_safety.analysis.prove.results import plain_value

    assert result.trace is not None
    return {
        "kind": "trace",
        "finding": f"refuted:{result.id}",
        "spec": case_spec(spec),
        "plant": {"kind": plant, "options": dict(plant_options or {})},
        "seed": 0,
        "steps": [
            {"state": {k: plain_value(v) for k, v in s.state.items()}, "action": s.action}
            for s in result.trace.steps
        ],
        "expected": {"violated": [result.id]},
        "note": result.message,
    }
