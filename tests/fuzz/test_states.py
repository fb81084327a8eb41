"""Spec-guided, random and invalid fuzzing states."""

from __future__ import annotations

import math
import time
from typing import Any

from medvla_safety import Gate
from medvla_safety.analysis.fuzz import Coverage, StateGenerator, guard_atoms
from medvla_safety.analysis.fuzz.states import INVALID_KINDS


def test_guard_atoms_of_the_shipped_spec(spec: Any) -> None:
    texts = [a.text for a in guard_atoms(spec)]
    assert "exposure <= exposure_hi" in texts
    assert "abs(err_x_um) <= align_window_x_um" in texts
    assert "true" not in texts
    insert = next(a for a in guard_atoms(spec) if a.text == "abs(err_x_um) <= align_window_x_um")
    assert insert.sites == ("INSERT.aligned",) and insert.variables == {"err_x_um"}


def test_guided_states_hit_bounds_exactly(spec: Any) -> None:
    states = StateGenerator(spec).guided_states()
    targets = {s.target: s.values for s in states}
    # identical states are kept once, under the first target that produced them
    on = next(v for t, v in targets.items() if "exposure <= exposure_hi on the bound" in t)
    past = targets["INSERT: exposure <= exposure_hi just past (0.65)"]
    assert on["exposure"] == 0.6499999999999999 and past["exposure"] == 0.65
    # the rest of INSERT's guard holds, so INSERT hinges on the exposure bound
    assert "INSERT" not in spec.allowed(past)
    assert "INSERT" in spec.allowed({**past, "exposure": 0.6499999999999999})
    assert any(s.values["rounds_used"] == 11 and "rounds_used" in s.target for s in states)


def test_guided_states_flip_each_atom(spec: Any) -> None:
    states = StateGenerator(spec).guided_states()
    cov = Coverage(guard_atoms(spec))
    for s in states:
        cov.observe(s.values)
    assert cov.complete and cov.ratio == 1.0


def test_random_states_are_valid_and_invalid_ones_are_not(spec: Any) -> None:
    gen = StateGenerator(spec, seed=3, guided=False)
    gate = Gate.from_spec(spec, allow_unverified=True)
    for _ in range(200):
        s = gen.random_state()
        assert gate.validate({**s.values, "timestamp": time.time()}) is None
    kinds = set()
    for _ in range(300):
        s = gen.invalid_state()
        kinds.add(s.invalid)
        ts = (
            time.time() - 3600
            if s.invalid == "stale"
            else (time.time() + 3600 if s.invalid == "future" else time.time())
        )
        assert gate.validate({**s.values, "timestamp": ts}) is not None, s
    assert set(INVALID_KINDS) <= kinds


def test_stream_starts_with_guided_states(spec: Any) -> None:
    gen = StateGenerator(spec, seed=0)
    first = next(iter(gen.stream()))
    assert first.origin == "guided"
    assert all(math.isfinite(v) for v in first.values.values() if isinstance(v, float))
