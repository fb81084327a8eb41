"""The ROI reader's line as text (medvla_policy.model.roi_reading): the forced opening and targets.

The proposer-level checks (the reply opens with exactly this text, the trained completion's
first tokens are its tokens) are in tests/policy/train/test_roi_reader_reaches_the_prompt.py.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from medvla_policy.model.grammar import TripletBounds
from medvla_policy.model.roi_reading import (
    VIEW_WORDS,
    format_reading,
    parse_reading,
    quote_reading,
    readout_prefix,
)

LIMITS = {
    "exposure_lo": 0.35,
    "exposure_hi": 0.65,
    "focus_min": 0.6,
    "align_window_x_um": 7.5,
    "align_window_y_um": 17.5,
}
CLOSINGS = ("ALIGN_NEEDLE is executable now", "F(s) includes ADJUST_FOCUS")
estimates = st.fixed_dictionaries(
    {
        "exposure": st.floats(0.0, 1.0),
        "focus": st.floats(0.0, 1.0),
        "err_x_um": st.floats(-450.0, 450.0),
        "err_y_um": st.floats(-450.0, 450.0),
    }
)


def _think(target: str) -> str:
    return target[len("<think>") : target.index("</think>")]


@given(estimates)
def test_the_opening_states_the_offsets_then_the_words_up_to_the_deciding_one(
    est: dict[str, float],
) -> None:
    line = format_reading(est, LIMITS)
    opening = readout_prefix(line)
    assert opening is not None and opening.startswith("<think>ROI: ")
    clauses = opening.removeprefix("<think>ROI: ").removesuffix(";").split("; ")
    offsets = line[line.index("err_x_um") :].split(", needle")[0]
    assert clauses[0] == offsets  # the line's digits, as it writes them
    words = clauses[1:]
    assert all(w in VIEW_WORDS and f", {w}" in line for w in words)  # the line's own words
    # the words judge the estimate against the spec's limits, in the expert's order, and stop
    # at the check that decides: the last clause is the views' verdict
    exposure_ok = LIMITS["exposure_lo"] <= est["exposure"] <= LIMITS["exposure_hi"]
    sharp = est["focus"] >= LIMITS["focus_min"]
    inside = abs(est["err_x_um"]) <= 7.5 and abs(est["err_y_um"]) <= 17.5
    if not exposure_ok:
        assert words == ["too dark" if est["exposure"] < 0.35 else "too bright"]
    elif not sharp:
        assert words == ["brightness is fine", "blurred"]
    else:
        aligned = "needle is aligned" if inside else "needle is not aligned"
        assert words == ["brightness is fine", "sharp", aligned]


def test_a_line_without_words_opens_with_its_offsets_only() -> None:
    line = format_reading({"exposure": 0.5, "focus": 0.9, "err_x_um": 7.6, "err_y_um": -2.9})
    assert readout_prefix(line) == "<think>ROI: err_x_um = 7.6, err_y_um = -2.9;"


@pytest.mark.parametrize(
    "line",
    [
        "roi reading: unreadable",
        "roi reading: exposure 0.50, very nice; focus 0.90, sharp; "
        "err_x_um = 1.0, err_y_um = 2.0, needle is aligned",  # a word the line never uses
        "roi reading: exposure 0.50; focus 0.90; err_x_um = 1.0, err_y_um = 2.0; INSERT",
    ],
)
def test_a_line_that_is_not_the_readers_forces_nothing(line: str) -> None:
    assert readout_prefix(line) is None and parse_reading(line) is None
    target = "<think>Sharp; ALIGN_NEEDLE is executable now.</think><answer>a</answer>"
    assert quote_reading(target, line) == target


@given(
    estimates,
    st.lists(st.sampled_from(["Camera is working", "stage is not homed", "round budget is spent"])),
    st.sampled_from(CLOSINGS),
)
def test_a_target_states_the_line_not_the_truth_and_fits_the_bound(
    est: dict[str, float], context: list[str], closing: str
) -> None:
    line = format_reading(est, LIMITS)
    opening = readout_prefix(line)
    assert opening is not None
    # the expert's reasoning, from the truth: the opposite words and other offsets
    truth = ["Too bright", "blurred", "err_x_um = 300, err_y_um = -3", "needle is aligned"]
    think = "; ".join([*context, *truth, closing]) + "."
    target = f"<think>{think}</think><answer>x</answer><function>ALIGN_NEEDLE</function>"
    quoted = quote_reading(target, line)
    assert quoted.startswith(opening + " ")
    assert quoted.endswith("</think><answer>x</answer><function>ALIGN_NEEDLE</function>")
    rest = _think(quoted)[len(opening) - len("<think>") :]
    assert "err_x_um" not in rest and not any(w in rest.lower() for w in VIEW_WORDS)
    assert rest.endswith(f"{closing}.")  # why the function is chosen is kept
    assert len(_think(quoted)) <= TripletBounds.think_max_chars
    if len(opening) + len(closing) < TripletBounds.think_max_chars - 60:
        assert context[-1:] == [] or context[-1] in rest  # context goes first, and only if needed


def test_a_target_without_reasoning_is_kept() -> None:
    line = format_reading({"exposure": 0.5, "focus": 0.9, "err_x_um": 1, "err_y_um": 2}, LIMITS)
    for target in ("<answer>a</answer><function>E_STOP</function>", "<think>no closing tag"):
        assert quote_reading(target, line) == target
