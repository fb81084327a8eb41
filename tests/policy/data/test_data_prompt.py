"""The compact, versioned prompt, its vision mode, and the HF proposer asking with it."""

from __future__ import annotations

from typing import Any

import pytest

from medvla_policy.errors import ProposerOptionError
from medvla_policy.prompt import (
    COMPACT_PROMPT_VERSION,
    PROMPT_VERSION,
    projected_allowed,
    prompt_for,
)
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import load_spec
from tests.policy.data.conftest import MISALIGNED

SPEC = load_spec("electrode-implantation-v1")
IMAGE_VARS = {"exposure", "focus", "err_x_um", "err_y_um"}


def obs(state: dict[str, Any], images: tuple[Any, ...] = ("a", "b")) -> ProposerInput:
    return ProposerInput(
        0, images, "Go on.", state, SPEC.allowed(state), SPEC.function_names, SPEC.id
    )


def test_the_compact_prompt_is_versioned_and_a_fifth_of_the_long_one() -> None:
    o = obs(MISALIGNED)
    short, long = prompt_for(o), prompt_for(o, version=PROMPT_VERSION)
    assert short.version == COMPACT_PROMPT_VERSION and long.version == PROMPT_VERSION
    assert len(short.system + short.user) * 4 < len(long.system + long.user)
    assert "err_x_um=40" in short.user and short.n_images == 2
    assert short.user.splitlines()[-1] == "F(s): " + ", ".join(
        f for f in SPEC.function_names if f in SPEC.allowed(MISALIGNED)
    )
    with pytest.raises(ValueError, match="unknown prompt version"):
        prompt_for(o, version="v0")


def test_vision_mode_shows_what_the_rest_of_the_state_decides() -> None:
    dark = dict(MISALIGNED, exposure=0.1)
    p = prompt_for(obs(dark), observation_mode="vision")
    assert not any(f"{v}=" in p.user for v in IMAGE_VARS)
    # exposure is unknown to the text: ALIGN_NEEDLE and INSERT may be executable, for all it says
    shown = set(p.user.splitlines()[-1].removeprefix("F(s): ").split(", "))
    assert shown == set(projected_allowed(SPEC, dark, IMAGE_VARS)) == set(SPEC.function_names)
    assert "ALIGN_NEEDLE" not in SPEC.allowed(dark)
    # the parts the text does show still decide: latched means E_STOP only
    latched = dict(MISALIGNED, estop_latched=True)
    assert projected_allowed(SPEC, latched, IMAGE_VARS) == {"E_STOP"}


def test_the_hf_proposer_rejects_an_unknown_prompt_version_before_loading() -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer

    with pytest.raises(ProposerOptionError, match="prompt_version"):
        HFVisionLanguageProposer(model_path="/nonexistent", prompt_version="v0")
    with pytest.raises(ProposerOptionError, match="observation"):
        HFVisionLanguageProposer(model_path="/nonexistent", observation="pixels")


@pytest.mark.slow
def test_the_hf_proposer_asks_with_the_prompt_it_was_trained_on(tiny_vlm: Any, frames: Any) -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer

    p = HFVisionLanguageProposer(
        model_path=tiny_vlm,
        constraint="off",
        prompt_version=COMPACT_PROMPT_VERSION,
        observation="vision",
    )
    o = obs(MISALIGNED, images=frames)
    prompt, _ = p.prompt_inputs(o)
    assert prompt == prompt_for(o, observation_mode="vision")
    assert p.propose(o).meta["prompt_version"] == COMPACT_PROMPT_VERSION
