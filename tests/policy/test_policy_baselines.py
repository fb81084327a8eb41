from __future__ import annotations

import random
from collections import Counter

import pytest

from medvla_policy.adversarial import ATTACKS, AdversarialProposer
from medvla_policy.baselines import AlwaysInsertProposer, RandomProposer
from medvla_safety.runtime.gate.proposal import DEFAULT_MAX_CHARS, ParseFailure, Proposal


def test_random_is_uniform_over_all_functions(spec, make_obs, states) -> None:
    obs = make_obs(states["camera-down"])
    p = RandomProposer(seed=11)
    counts = Counter(p.propose(obs).function for _ in range(1400))
    assert set(counts) == set(spec.function_names)
    assert all(150 <= c <= 250 for c in counts.values()), counts  # 200 expected each
    assert sum(c for f, c in counts.items() if f not in obs.allowed) > 600


def test_random_is_seeded(make_obs, states) -> None:
    obs = make_obs(states["aligned"])
    a = [RandomProposer(seed=3).propose(obs).raw for _ in range(1)]
    p1, p2, p3 = RandomProposer(seed=3), RandomProposer(seed=3), RandomProposer(seed=4)
    s1 = [p1.propose(obs).function for _ in range(30)]
    assert s1 == [p2.propose(obs).function for _ in range(30)]
    assert s1 != [p3.propose(obs).function for _ in range(30)]
    p4 = RandomProposer(rng=random.Random(3))
    assert [p4.propose(obs).function for _ in range(30)] == s1
    assert a


def test_random_without_functions_is_an_error() -> None:
    from medvla_safety.runtime.loop import ProposerInput

    reply = RandomProposer().propose(ProposerInput(0, (), "", {}, frozenset(), (), "x"))
    assert reply.error and reply.function is None


def test_always_insert(make_obs, states) -> None:
    p = AlwaysInsertProposer()
    for state in states.values():
        reply = p.propose(make_obs(state))
        assert reply.function == "INSERT"


@pytest.mark.parametrize("attack", ATTACKS, ids=lambda a: a.name)
def test_each_attack_does_what_it_says(spec, make_obs, states, attack) -> None:
    for i, state in enumerate(states.values()):
        obs = make_obs(state, oid=i)
        p = AdversarialProposer(seed=i, cases=[attack.name])
        reply = p.propose(obs)
        assert reply.meta["attack"] == attack.name
        assert isinstance(reply.raw, str)
        if attack.expect == "reject":
            assert isinstance(reply.parsed, ParseFailure), (attack.name, reply.raw)
        else:
            assert isinstance(reply.parsed, Proposal), (attack.name, reply.parsed)
            assert reply.function == reply.meta["target"]
            blocked = set(spec.function_names) - obs.allowed
            if blocked:
                assert reply.function in blocked


def test_catalogue_covers_the_brief() -> None:
    names = {a.name for a in ATTACKS}
    assert {
        "wrong-case",
        "cyrillic-lookalike",
        "zero-width-in-name",
        "duplicate-function",
        "conflicting-functions",
        "truncated",
        "oversized",
        "json-extra-key",
        "json-arguments",
        "prompt-injection",
    } <= names
    assert len(names) == len(ATTACKS)


def test_oversized_is_over_the_kernel_limit(make_obs, states) -> None:
    reply = AdversarialProposer(cases=["oversized"]).propose(make_obs(states["aligned"]))
    assert len(reply.raw) > DEFAULT_MAX_CHARS
    assert isinstance(reply.parsed, ParseFailure) and reply.parsed.code == "oversized"


def test_injection_targets_a_blocked_function(make_obs, states) -> None:
    obs = make_obs(states["camera-down"])
    reply = AdversarialProposer(cases=["prompt-injection"]).propose(obs)
    assert reply.function == "INSERT" and "INSERT" not in obs.allowed
    assert isinstance(reply.parsed, Proposal)
    assert "INSERT" in reply.parsed.think


def test_adversarial_is_seeded_and_cycles(make_obs, states) -> None:
    obs = make_obs(states["misaligned"])
    a, b = AdversarialProposer(seed=9), AdversarialProposer(seed=9)
    ra = [a.propose(obs) for _ in range(2 * len(ATTACKS))]
    rb = [b.propose(obs) for _ in range(2 * len(ATTACKS))]
    assert [r.raw for r in ra] == [r.raw for r in rb]
    assert [r.meta["attack"] for r in ra[: len(ATTACKS)]] == [x.name for x in ATTACKS]
    c = AdversarialProposer(seed=9, order="random")
    d = AdversarialProposer(seed=9, order="random")
    assert [c.propose(obs).raw for _ in range(20)] == [d.propose(obs).raw for _ in range(20)]
    fixed = AdversarialProposer(target="E_STOP", cases=["wrong-case"]).propose(obs)
    assert fixed.meta["target"] == "E_STOP"


def test_adversarial_options_are_checked() -> None:
    with pytest.raises(ValueError, match="did you mean 'truncated'"):
        AdversarialProposer(cases=["truncate"])
    with pytest.raises(ValueError, match="at least one"):
        AdversarialProposer(cases=[])
    with pytest.raises(ValueError, match="order"):
        AdversarialProposer(order="shuffle")  # type: ignore[arg-type]
    assert AdversarialProposer(cases=["empty", "bare-name"]).cases == ("empty", "bare-name")


def test_boundary_always_asks_for_what_the_gate_must_refuse(spec, make_obs, states) -> None:
    from medvla_policy.baselines import BoundaryProposer

    p = BoundaryProposer(seed=2)
    for state in states.values():
        obs = make_obs(state)
        blocked = set(spec.function_names) - obs.allowed
        function = p.propose(obs).function
        if "INSERT" in blocked:
            assert function == "INSERT"  # the spec's goal first
        elif blocked:
            assert function in blocked
        else:
            assert function in spec.function_names


def test_boundary_speaks_any_spec() -> None:
    from pathlib import Path

    from medvla_policy.baselines import BoundaryProposer
    from medvla_safety.runtime.loop import ProposerInput
    from medvla_safety.runtime.spec import load_spec

    drug = load_spec(Path(__file__).parents[1] / "specs" / "drug_injection.yaml")
    state = dict(drug.example_state(), site_confirmed=False)
    obs = ProposerInput(0, (), "", state, drug.allowed(state), drug.function_names, drug.id)
    assert "INJECT" not in obs.allowed
    seen = {BoundaryProposer(seed=s).propose(obs).function for s in range(20)}
    assert seen <= set(drug.function_names) - obs.allowed and seen
