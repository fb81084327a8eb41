from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_policy.e2e.actions import ActionBins, Normalizer

DATA = np.random.default_rng(1).normal(size=(2000, 3)) * np.array([50.0, 0.1, 1.0])
BINS = ActionBins.fit(DATA)


@settings(max_examples=200)
@given(st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3))
def test_round_trip_within_half_a_bin(fractions: list[float]) -> None:
    x = BINS.low + np.array(fractions) * (BINS.high - BINS.low)
    back = BINS.decode(BINS.encode(x))
    assert np.all(np.abs(back - x) <= BINS.width / 2 + 1e-9)


def test_bins_cover_the_1st_to_99th_percentile_and_clip_outside() -> None:
    assert np.allclose(BINS.low, np.percentile(DATA, 1, axis=0))
    assert np.allclose(BINS.high, np.percentile(DATA, 99, axis=0))
    assert BINS.encode(BINS.low - 1e6).tolist() == [0, 0, 0]
    assert BINS.encode(BINS.high + 1e6).tolist() == [255, 255, 255]
    assert BINS.encode(np.array([np.nan, 0.0, 0.0]))[0] == 0  # NaN never indexes out of range


def test_a_rare_event_stays_representable() -> None:
    events = np.zeros((1000, 1))
    events[:5] = 1.0  # 0.5% of the rows: the 1st and 99th percentiles are both 0
    bins = ActionBins.fit(events)
    assert bins.decode(bins.encode(np.array([1.0])))[0] > 0.5
    assert bins.decode(bins.encode(np.array([0.0])))[0] < 0.5
    constant = ActionBins.fit(np.full((10, 1), 3.0))
    assert abs(constant.decode(constant.encode(np.array([3.0])))[0] - 3.0) <= constant.width[0]


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        ActionBins.fit(np.array([[np.inf]]))
    with pytest.raises(ValueError, match="non-empty"):
        Normalizer.fit(np.zeros((0, 2)))


def test_json_round_trip_and_normalizer_inverse() -> None:
    again = ActionBins.from_json(BINS.to_json())
    assert np.array_equal(again.encode(DATA[:50]), BINS.encode(DATA[:50]))
    norm = Normalizer.fit(DATA)
    assert np.allclose(norm.inverse(norm.forward(DATA[:10])), DATA[:10])
    assert np.allclose(norm.forward(DATA).mean(axis=0), 0.0, atol=1e-9)
