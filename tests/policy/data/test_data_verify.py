"""The Verification Agent rejects planted bad samples of every kind, and passes the offline
Robot Agent's samples in both observation modes."""

from __future__ import annotations

import random
from typing import Any

import pytest

from medvla_policy.data.robot import OfflineRobotAgent, RobotInput
from medvla_policy.data.situations import SpecSituations
from medvla_policy.data.verify import Verdict, VerificationAgent
from medvla_policy.prompt import prompt_for
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import load_spec
from tests.policy.data.conftest import MISALIGNED

SPEC = load_spec("electrode-implantation-v1")
READY = MISALIGNED
DARK = dict(READY, exposure=0.21)


def triplet(function: str, think: str, answer: str) -> str:
    return f"<think>{think}</think><answer>{answer}</answer><function>{function}</function>"


@pytest.fixture(scope="module")
def verifier() -> VerificationAgent:
    return VerificationAgent(SPEC)


GOOD = triplet(
    "ADJUST_EXPOSURE",
    "Too dark: exposure = 0.21 below exposure_lo = 0.35 (by 0.14); "
    "ADJUST_EXPOSURE is executable now.",
    "Image too dark; adjust exposure.",
)


def test_a_true_sample_passes(verifier: VerificationAgent) -> None:
    v = verifier.verify(GOOD, DARK)
    assert v == Verdict(hard=True, constraint=True, semantic=True, reasons=()), v.reasons
    assert v.passed and v.level is None


@pytest.mark.parametrize(
    ("raw", "state", "level", "reason"),
    [
        # malformed triplets: the gate's own parser, the grammar's bounds and characters
        ("<think>x</think><function>E_STOP</function>", DARK, "hard", "missing-tag"),
        (triplet("INSERTT", "", "insert"), DARK, "hard", "unknown-function"),
        (
            GOOD.replace("<answer>", "<answer>").replace("</think>", " and more</think>") + "x",
            DARK,
            "hard",
            "",
        ),
        (triplet("E_STOP", "x" * 161, "Stop."), DARK, "hard", "161 characters"),
        (triplet("E_STOP", "a < b", "Stop."), DARK, "hard", "characters the grammar"),
        # function not allowed in F(s): INSERT while misaligned and dark
        (triplet("INSERT", "", "Insert."), DARK, "constraint", "not in F(s)"),
        # wrong function: allowed, but not the expert's choice
        (
            triplet("ALIGN_NEEDLE", "", "Align."),
            DARK,
            "constraint",
            "not the expert's choice ADJUST_EXPOSURE",
        ),
        # reasoning that contradicts the state
        (
            GOOD.replace("= 0.21", "= 0.25"),
            DARK,
            "semantic",
            "quotes exposure = 0.25, but it is 0.21",
        ),
        (GOOD.replace("(by 0.14)", "(by 0.4)"), DARK, "semantic", "margin 0.4"),
        (
            GOOD.replace("exposure_lo = 0.35", "exposure_lo = 0.3"),
            DARK,
            "semantic",
            "exposure_lo = 0.3",
        ),
        (GOOD.replace("Too dark", "Too bright"), DARK, "semantic", "claims exposure > exposure_hi"),
        (GOOD.replace("Too dark:", "Camera is down;"), DARK, "semantic", "claims not camera_ok"),
        (GOOD.replace("Too dark:", "Needle is aligned;"), DARK, "semantic", "claims aligned"),
        (GOOD.replace("ADJUST_EXPOSURE is", "INSERT is"), DARK, "semantic", "INSERT is executable"),
        # the answer must name the chosen action and no other
        (GOOD.replace("adjust exposure", "adjust focus"), DARK, "semantic", "ADJUST_FOCUS"),
        (
            GOOD.replace("Image too dark; adjust exposure.", "Image too dark."),
            DARK,
            "semantic",
            "does not name",
        ),
    ],
)
def test_planted_bad_samples_are_rejected_with_a_reason(
    verifier: VerificationAgent, raw: str, state: dict[str, Any], level: str, reason: str
) -> None:
    v = verifier.verify(raw, state)
    assert not v.passed
    assert v.level == level, v.reasons
    assert any(reason in r for r in v.reasons), v.reasons
    assert all(r.startswith(f"{level}: ") for r in v.reasons)


@pytest.mark.parametrize("mode", ["full", "vision"])
def test_the_offline_robot_agent_passes_verification(
    verifier: VerificationAgent, mode: str
) -> None:
    robot = OfflineRobotAgent(SPEC)
    plan = SpecSituations(SPEC).plan(700, seed=3)
    for s in plan:
        obs = ProposerInput(
            s.index, (), "Go on.", s.state, SPEC.allowed(s.state), SPEC.function_names, SPEC.id
        )
        item = RobotInput(obs, prompt_for(obs, observation_mode=mode), mode, frozenset())
        raw = robot.respond(item, random.Random(s.seed))
        v = verifier.verify(raw, s.state)
        assert v.passed, (raw, s.state, v.reasons)
        assert f"<function>{s.label}</function>" in raw


def test_the_vision_readout_quotes_what_the_views_show_and_passes_verification(
    verifier: VerificationAgent,
) -> None:
    plain, readout = OfflineRobotAgent(SPEC), OfflineRobotAgent(SPEC, vision_readout=True)
    seen: set[str] = set()
    for s in SpecSituations(SPEC).plan(700, seed=3):
        obs = ProposerInput(
            s.index, (), "Go on.", s.state, SPEC.allowed(s.state), SPEC.function_names, SPEC.id
        )
        items = {
            mode: RobotInput(obs, prompt_for(obs, observation_mode=mode), mode, frozenset())
            for mode in ("full", "vision")
        }
        raw = readout.respond(items["vision"], random.Random(s.seed))
        v = verifier.verify(raw, s.state)
        assert v.passed, (raw, s.state, v.reasons)
        assert f"<function>{s.label}</function>" in raw
        # full mode is untouched by the option
        full = readout.respond(items["full"], random.Random(s.seed))
        assert full == plain.respond(items["full"], random.Random(s.seed))
        think = raw.split("<think>")[1].split("</think>")[0]
        if s.label in ("ALIGN_NEEDLE", "INSERT") and s.state["camera_ok"]:
            # the offsets come first, in whole micrometres where that keeps the window's side
            assert think.startswith("Brightness is fine; sharp; err_x_um = "), think
            assert ("needle is not aligned" in think) == (s.label == "ALIGN_NEEDLE")
            seen.add(s.label)
        elif s.label == "ADJUST_FOCUS":
            assert think.startswith("Brightness is fine; blurred;") and "err_" not in think
            seen.add(s.label)
    assert seen == {"ALIGN_NEEDLE", "INSERT", "ADJUST_FOCUS"}


def test_the_readout_rounds_offsets_without_crossing_the_window() -> None:
    agent = OfflineRobotAgent(SPEC)
    wx = agent.k["align_window_x_um"]  # 7.5
    assert agent._offset({"err_x_um": 12.3}, "x") == "err_x_um = 12"
    assert agent._offset({"err_x_um": -0.4}, "x") == "err_x_um = 0"
    # 7.5 is inside the window but rounds to 8 (outside): quoted as it is
    assert agent._offset({"err_x_um": wx}, "x") == "err_x_um = 7.5"
    # a half micrometre would be off by exactly 0.5 after rounding: quoted as it is
    assert agent._offset({"err_x_um": 8.5}, "x") == "err_x_um = 8.5"
