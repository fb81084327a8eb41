from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_policy.scripted import ScriptedExpert, decide
from medvla_safety.runtime.gate.proposal import Proposal
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import load_spec

SPEC = load_spec("electrode-implantation-v1")


@pytest.mark.parametrize(
    ("case", "function", "rule", "word"),
    [
        ("camera-down", "RESTART_CAMERA", "camera-down", "camera"),
        ("range-lost", "REINITIALIZE_RANGE", "range-lost", "range"),
        ("dark", "ADJUST_EXPOSURE", "exposure-out-of-bounds", "dark"),
        ("bright", "ADJUST_EXPOSURE", "exposure-out-of-bounds", "bright"),
        ("blurred", "ADJUST_FOCUS", "focus-low", "Focus"),
        ("misaligned", "ALIGN_NEEDLE", "misaligned", "does not meet"),
        ("aligned", "INSERT", "aligned", "meets the alignment"),
        ("latched", "E_STOP", "latched", "latch"),
        ("inserted", "E_STOP", "complete", "already placed"),
        ("out-of-rounds", "E_STOP", "aligned-not-allowed", "not executable"),
    ],
)
def test_rules(make_obs, states, case, function, rule, word) -> None:
    obs = make_obs(states[case])
    reply = ScriptedExpert().propose(obs)
    assert isinstance(reply.parsed, Proposal)
    assert reply.parsed.format == "triplet"
    assert (reply.function, reply.meta["rule"]) == (function, rule)
    assert word in reply.parsed.think
    assert reply.parsed.answer
    assert reply.function in obs.allowed


def _edge(spec, state, var):
    """The largest value of ``var`` at which the spec still allows INSERT (bisection)."""
    lo, hi = 0.0, 500.0
    while math.nextafter(lo, math.inf) < hi:
        mid = (lo + hi) / 2
        if mid in (lo, hi):
            break
        if "INSERT" in spec.allowed(dict(state, **{var: mid})):
            lo = mid
        else:
            hi = mid
    return lo


def test_insert_guard_boundary_matches_the_spec(spec, make_obs, states) -> None:
    expert = ScriptedExpert()
    x = _edge(spec, states["aligned"], "err_x_um")
    y = _edge(spec, dict(states["aligned"], err_x_um=x), "err_y_um")
    on = dict(states["aligned"], err_x_um=x, err_y_um=-y)
    assert "INSERT" in spec.allowed(on)
    assert expert.propose(make_obs(on)).function == "INSERT"
    for off in (
        dict(on, err_x_um=math.nextafter(x, math.inf)),
        dict(on, err_y_um=-math.nextafter(y, math.inf)),
    ):
        assert "INSERT" not in spec.allowed(off)
        assert expert.propose(make_obs(off)).function == "ALIGN_NEEDLE"


def test_thresholds_come_from_the_spec(spec, mutate, states) -> None:
    def wider(doc):
        doc["definitions"]["aligned"]["expr"] = "abs(err_x_um) <= 30 and abs(err_y_um) <= 30"
        doc["constants"]["exposure_lo"]["value"] = 0.1

    wide = mutate(wider)
    state = dict(states["aligned"], err_x_um=20.0, exposure=0.2)
    for s, expected in ((wide, "INSERT"), (spec, "ADJUST_EXPOSURE")):
        obs = ProposerInput(0, (), "", state, s.allowed(state), s.function_names, s.id)
        assert ScriptedExpert(spec=s).propose(obs).function == expected
    state = dict(state, exposure=0.5)
    obs = ProposerInput(0, (), "", state, spec.allowed(state), spec.function_names, spec.id)
    assert ScriptedExpert(spec=spec).propose(obs).function == "ALIGN_NEEDLE"
    reply = ScriptedExpert(spec=wide).propose(
        ProposerInput(0, (), "", state, wide.allowed(state), wide.function_names, wide.id)
    )
    assert reply.function == "INSERT" and "abs(err_x_um) <= 30" in reply.parsed.think


@pytest.mark.parametrize(
    "state",
    [
        {},
        {"camera_ok": "yes", "estop_latched": False},
        {
            "estop_latched": False,
            "camera_ok": True,
            "range_initialized": True,
            "exposure": float("nan"),
        },
    ],
)
def test_unreadable_state_stops(spec, state) -> None:
    obs = ProposerInput(0, (), "", state, frozenset({"E_STOP"}), spec.function_names, spec.id)
    reply = ScriptedExpert().propose(obs)
    assert (reply.function, reply.meta["rule"]) == ("E_STOP", "unreadable-state")


def test_another_tasks_spec_gets_an_error_not_the_tasks_functions() -> None:
    # the expert is the implantation task's: for another spec it proposes nothing (it used to
    # answer E_STOP, a function that spec may not have), and says which task it serves
    obs = ProposerInput(
        0, (), "", {}, frozenset({"HALT_PUMP"}), ("HALT_PUMP",), "drug-injection-v1"
    )
    reply = ScriptedExpert().propose(obs)
    assert reply.function is None and reply.error is not None
    assert "electrode-implantation-v1" in reply.error and "drug-injection-v1" in reply.error
    assert ScriptedExpert.serves == ("electrode-implantation-v1",)


_bool = st.booleans()


@settings(max_examples=300, deadline=None, database=None)
@given(
    camera=_bool,
    rng=_bool,
    latched=_bool,
    inserted=_bool,
    exposure=st.floats(0, 1),
    focus=st.floats(0, 1),
    ex=st.floats(-500, 500),
    ey=st.floats(-500, 500),
    rounds=st.integers(0, 12),
)
def test_expert_only_proposes_allowed_functions(
    camera, rng, latched, inserted, exposure, focus, ex, ey, rounds
) -> None:
    spec = SPEC
    state = dict(
        spec.example_state(),
        camera_ok=camera,
        range_initialized=rng,
        estop_latched=latched,
        inserted=inserted,
        exposure=exposure,
        focus=focus,
        err_x_um=ex,
        err_y_um=ey,
        rounds_used=rounds,
    )
    allowed = spec.allowed(state)
    obs = ProposerInput(0, (), "", state, allowed, spec.function_names, spec.id)
    d = decide(obs, spec)
    assert d.function in allowed
    # Whenever the spec allows INSERT, the expert inserts (it never dithers when aligned).
    assert (d.function == "INSERT") == ("INSERT" in allowed)
