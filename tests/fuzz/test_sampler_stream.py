"""The fuzzer's generated sampler draws exactly what DomainSampler draws, seed for seed.

Random states come from one generated function instead of one call per variable; a seed must
still give the same states (the campaign's findings, first indices and the benchmarks'
uniform baselines depend on the stream), so it is held to DomainSampler here.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from medvla_safety.analysis.fuzz.states import StateGenerator
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.spec.domain import DomainSampler

SPECS = ["electrode-implantation-v1", str(Path(__file__).parents[1] / "specs/drug_injection.yaml")]


@pytest.mark.parametrize("spec_ref", SPECS)
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_random_states_are_domain_sampler_draws(spec_ref: str, seed: int) -> None:
    spec = load_spec(spec_ref)
    gen = StateGenerator(spec, seed, guided=False)
    reference = DomainSampler(spec, random.Random(seed))
    for _ in range(300):
        got = gen.random_state()
        want = reference()
        assert got.values == want and got.origin == "random" and got.target == ""
        assert [type(v) for v in got.values.values()] == [type(v) for v in want.values()]
