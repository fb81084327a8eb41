"""DomainSampler: the documented draws, and the small-magnitude and rounding options."""

from __future__ import annotations

import random
from pathlib import Path

from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.spec.domain import DomainSampler

SECOND = Path(__file__).parents[1] / "specs" / "drug_injection.yaml"


def test_default_draws_are_the_documented_ones() -> None:
    spec = load_spec("electrode-implantation-v1")
    got = DomainSampler(spec, random.Random(7))()
    rng = random.Random(7)
    want: dict[str, object] = {
        "camera_ok": rng.random() < 0.5,
        "exposure": 0.0 + 1.0 * rng.random(),
        "focus": 0.0 + 1.0 * rng.random(),
        "range_initialized": rng.random() < 0.5,
        "err_x_um": -500.0 + 1000.0 * rng.random(),
        "err_y_um": -500.0 + 1000.0 * rng.random(),
        "estop_latched": rng.random() < 0.5,
    }
    members = next(v for v in spec.gate_variables if v.name == "phase").type.members
    want["phase"] = members[int(rng.random() * len(members))]
    want["inserted"] = rng.random() < 0.5
    want["rounds_used"] = rng.randint(0, 12)
    assert got == want


def test_small_and_digits_shape_reals_within_the_domain() -> None:
    spec = load_spec("electrode-implantation-v1")
    sample = DomainSampler(spec, random.Random(0), p_true=0.7, small=30.0, p_small=0.8, digits=3)
    states = [sample() for _ in range(400)]
    errs = [s[k] for s in states for k in ("err_x_um", "err_y_um")]
    assert all(-500.0 <= e <= 500.0 and round(e, 3) == e for e in errs)
    small = sum(abs(e) <= 30.0 for e in errs) / len(errs)
    assert 0.7 < small < 0.9  # 80% from the small range, ~6% of the rest falls in it too
    assert any(abs(e) > 30.0 for e in errs)
    assert 0.6 < sum(bool(s["camera_ok"]) for s in states) / len(states) < 0.8
    assert all(0.0 <= s["exposure"] <= 1.0 for s in states)


def test_small_range_outside_the_domain_falls_back_to_the_domain(tmp_path: Path) -> None:
    text = SECOND.read_text().replace("range: [0.0, 10.0]", "range: [100.0, 200.0]")
    assert "range: [100.0, 200.0]" in text
    path = tmp_path / "far.yaml"
    path.write_text(text)
    spec = load_spec(path)
    sample = DomainSampler(spec, random.Random(1), small=30.0, digits=1)
    values = [sample()["line_pressure"] for _ in range(200)]
    assert all(100.0 <= v <= 200.0 and round(v, 1) == v for v in values)
    assert max(values) - min(values) > 50.0
