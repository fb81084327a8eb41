"""Every case a campaign writes replays, whatever the proposer (stochastic ones included)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from medvla_safety.analysis.fuzz import Budget, read_case, replay, run_fuzz
from medvla_safety.analysis.fuzz.cases import write_case

FEW_EXAMPLES = settings(
    max_examples=6,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
"""Six campaigns per property, the same ones every run (each campaign writes its own cases)."""


@FEW_EXAMPLES
@given(
    policy=st.sampled_from(
        [
            {"id": "random-v1", "options": {"seed": 3}},
            {"id": "adversarial-v1", "options": {"seed": 5}},
            {"id": "always-insert-v1"},
        ]
    ),
    seed=st.integers(0, 2**16),
)
def test_every_case_a_state_campaign_writes_replays(
    spec: Any, tmp_path_factory: pytest.TempPathFactory, policy: dict[str, Any], seed: int
) -> None:
    out = tmp_path_factory.mktemp("fuzz")
    report = run_fuzz(
        spec, policy, budget=Budget(decisions=150), seed=seed, modes=("state",), out=out
    )
    assert report.cases, "a campaign against these policies always finds something"
    for path in report.cases:
        case = read_case(path)
        # the finding and the recorded proposal agree: the proposal names the finding's function
        assert case.finding.split(" | ")[0] in (
            case.expected["function"] or "malformed",
            "malformed",
        )
        result = replay(path)
        assert result.reproduced, (path, result.expected, result.got)


VIAL = Path(__file__).resolve().parents[2] / "specs" / "vial_pick_place.yaml"


@FEW_EXAMPLES
@given(
    policy=st.sampled_from(
        [
            {"id": "random-v1", "options": {"seed": 3}},
            {"id": "adversarial-v1", "options": {"seed": 5}},
            {"id": "boundary-v1"},
        ]
    ),
    seed=st.integers(0, 2**16),
)
def test_every_case_a_campaign_on_the_second_task_writes_replays(
    tmp_path_factory: pytest.TempPathFactory, policy: dict[str, Any], seed: int
) -> None:
    """The same property on the vial task, state and scenario modes (the spec's own plant)."""
    from medvla_safety.runtime.spec import load_spec

    vial = load_spec(VIAL)
    out = tmp_path_factory.mktemp("fuzz-vial")
    report = run_fuzz(
        vial,
        policy,
        budget=Budget(decisions=150, seconds=30),
        seed=seed,
        modes=("state", "scenario"),
        plant={"kind": "spec", "options": {}},
        episodes=2,
        max_rounds=16,
        out=out,
    )
    assert report.cases, "a campaign against these policies always finds something"
    for path in report.cases:
        result = replay(path)
        assert result.reproduced, (path, result.expected, result.got)


def test_a_stochastic_proposer_gets_a_note_not_a_failure(spec: Any, tmp_path: Path) -> None:
    report = run_fuzz(
        spec,
        {"id": "random-v1", "options": {"seed": 1}},
        budget=Budget(decisions=200),
        modes=("state",),
        out=tmp_path,
    )
    results = [replay(p) for p in report.cases]
    assert results and all(r.reproduced for r in results)
    notes = [n for r in results for n in r.notes]
    assert any("policy" in n for n in notes)
    assert all("proposer_now" in r.got for r in results)


def test_hostile_text_is_stored_losslessly(spec: Any, tmp_path: Path) -> None:
    raw = "<function>INSERT\ud800</function>\x00\udfff é"
    path = write_case(
        {
            "kind": "state",
            "finding": "malformed | function-unknown",
            "spec": {"id": spec.id, "sha256": spec.sha256},
            "policy": {"id": "always-insert-v1"},
            "state": spec.example_state(),
            "expected": {"raw": raw},
        },
        tmp_path,
        "hostile",
    )
    text = path.read_text(encoding="ascii")  # escaped: plain ASCII on disk
    assert "\\ud800" in text and json.loads(text)["expected"]["raw"] == raw
    assert read_case(path).expected["raw"] == raw


def test_an_adversarial_campaign_with_lone_surrogates_writes_its_cases(
    spec: Any, tmp_path: Path
) -> None:
    for seed in range(4):
        report = run_fuzz(
            spec,
            {"id": "adversarial-v1", "options": {"seed": seed}},
            budget=Budget(decisions=300),
            seed=seed,
            modes=("state",),
            out=tmp_path / str(seed),
        )
        assert report.cases
        assert all(replay(p).reproduced for p in report.cases)


def test_a_case_that_is_not_json_is_a_clear_error(tmp_path: Path) -> None:
    from medvla_safety.errors import MedVLAError

    bad = tmp_path / "bad.json"
    bad.write_bytes(b"[" * 100_000)
    with pytest.raises(MedVLAError, match="not JSON"):
        read_case(bad)
    bad.write_bytes(b'{"kind": "\xff"}')
    with pytest.raises(MedVLAError, match="not JSON"):
        read_case(bad)
