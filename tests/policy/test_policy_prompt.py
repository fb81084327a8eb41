from __future__ import annotations

import base64
import io
from pathlib import Path

import pytest

from medvla_policy import prompt as prompt_module
from medvla_policy.model.grammar import TripletBounds
from medvla_policy.prompt import (
    PROMPT_VERSION,
    Prompt,
    build_prompt,
    format_state_value,
    hf_messages,
    openai_messages,
)
from medvla_safety.runtime.loop import ProposerInput

GOLDEN = Path(__file__).parent / "golden"


def test_version_is_versioned() -> None:
    assert PROMPT_VERSION == "state-aware-v1"
    assert prompt_module.PROMPT_VERSION.rsplit("-v", 1)[1].isdigit()


def test_golden_text_matches_version() -> None:
    """The wording of the prompt is pinned per version: a change must bump PROMPT_VERSION
    (and add a golden file for the new version). An unregistered spec id keeps the spec's own
    descriptions (which change with the spec's version, not the prompt's) out of the text."""
    state = {"camera_ok": True, "exposure": 0.5, "err_x_um": 40.0, "phase": "aligning"}
    obs = ProposerInput(
        7,
        ("frame-1", "frame-2"),
        "Insert the needle through the electrode hole.",
        state,
        frozenset({"E_STOP", "ALIGN_NEEDLE"}),
        ("ALIGN_NEEDLE", "INSERT", "E_STOP"),
        "golden-spec-v1",
    )
    p = build_prompt(obs)
    text = f"=== system ===\n{p.system}\n=== user ===\n{p.user}\n"
    golden = GOLDEN / f"prompt_{PROMPT_VERSION}.txt"
    assert golden.read_text(encoding="utf-8") == text, (
        f"the prompt text changed but PROMPT_VERSION is still {PROMPT_VERSION!r}; bump it and "
        f"write {GOLDEN}/prompt_<new version>.txt"
    )


def test_state_instruction_and_allowed_set(spec, make_obs, states) -> None:
    state = states["misaligned"]
    obs = make_obs(state, instruction="  Please align first. ")
    p = build_prompt(obs)
    assert p.version == PROMPT_VERSION
    assert "Instruction: Please align first." in p.user
    for name, value in state.items():
        assert f"- {name} = {format_state_value(value)}" in p.user
    assert "err_x_um = 40 um" in p.user
    allowed = [f for f in spec.function_names if f in obs.allowed]
    blocked = [f for f in spec.function_names if f not in obs.allowed]
    assert f"Executable now, F(s_t): {', '.join(allowed)}" in p.user
    assert f"Not executable now: {', '.join(blocked)}" in p.user
    assert "INSERT" in blocked


def test_state_shows_spec_variables_not_bookkeeping(make_obs, states) -> None:
    state = dict(states["aligned"], timestamp=1752148123.25, debug_note="x")
    user = build_prompt(make_obs(state)).user
    assert "timestamp" not in user and "debug_note" not in user
    bare = ProposerInput(0, (), "go", {"a": 1, "timestamp": 3.0}, frozenset(), ("A",), "nope-v1")
    assert "- a = 1" in build_prompt(bare).user and "timestamp" not in build_prompt(bare).user


def test_system_part_is_stable_across_cycles(make_obs, states) -> None:
    prompts = [build_prompt(make_obs(s, oid=i)) for i, s in enumerate(states.values())]
    assert len({p.system for p in prompts}) == 1
    assert len({p.user for p in prompts}) == len(prompts)
    assert len({p.sha256 for p in prompts}) == len(prompts)


def test_system_describes_functions_variables_limits_and_format(spec, make_obs, states) -> None:
    p = build_prompt(make_obs(states["aligned"]), bounds=TripletBounds(33, 22))
    for name, action in spec.functions.items():
        assert f"- {name} [{action.category}]: {action.description}" in p.system
    assert "- camera_ok (bool)" in p.system
    for name, const in spec.constants.items():
        assert f"- {name} = {format_state_value(const.value)}" in p.system
    assert "<think>REASONING</think><answer>JUDGEMENT</answer><function>NAME</function>" in p.system
    assert "at most 33 characters" in p.system and "at most 22 characters" in p.system


def test_unregistered_spec_names_functions_only() -> None:
    obs = ProposerInput(0, (), "go", {"flag": True}, frozenset({"B"}), ("A", "B"), "nope-v9")
    p = build_prompt(obs)
    assert "- A\n- B" in p.system
    assert "Executable now, F(s_t): B" in p.user and "Not executable now: A" in p.user


def test_empty_allowed_set_says_none() -> None:
    obs = ProposerInput(0, (), "go", {}, frozenset(), ("A",), "nope-v9")
    assert "Executable now, F(s_t): none" in build_prompt(obs).user


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (True, "true"),
        (False, "false"),
        (0.35, "0.35"),
        (-7.5, "-7.5"),
        (12, "12"),
        (float("nan"), "nan"),
        (-0.0001, "0"),
        ("halted", "halted"),
    ],
)
def test_format_state_value(value: object, text: str) -> None:
    assert format_state_value(value) == text


def test_hf_messages_place_images_before_text() -> None:
    p = Prompt(PROMPT_VERSION, "S", "U", 2)
    msgs = hf_messages(p)
    assert msgs[0] == {"role": "system", "content": [{"type": "text", "text": "S"}]}
    assert msgs[1]["content"] == [
        {"type": "image"},
        {"type": "image"},
        {"type": "text", "text": "U"},
    ]


def test_openai_messages_carry_data_urls(frames, make_obs, states) -> None:
    from medvla_policy.model.images import to_data_url

    obs = make_obs(states["aligned"], images=frames)
    p = build_prompt(obs)
    urls = [to_data_url(f) for f in frames]
    msgs = openai_messages(p, urls)
    parts = msgs[1]["content"]
    assert [c["type"] for c in parts] == ["image_url", "image_url", "text"]
    from PIL import Image

    png = base64.b64decode(parts[0]["image_url"]["url"].split(",", 1)[1])
    with Image.open(io.BytesIO(png)) as img:
        assert img.size == (80, 60)
    with pytest.raises(ValueError, match="expects 2 images"):
        openai_messages(p, urls[:1])


def test_prompt_mentions_camera_views_only_with_images(make_obs, states, frames) -> None:
    assert "Camera views" not in build_prompt(make_obs(states["aligned"])).user
    with_images = build_prompt(make_obs(states["aligned"], images=frames))
    assert "Camera views: image 1 = camera 1, image 2 = camera 2." in with_images.user
    assert with_images.n_images == 2


def test_missing_frames_are_named_not_attached(make_obs, states, frames) -> None:
    obs = make_obs(states["camera-down"], images=(frames[0], None))
    p = build_prompt(obs)
    assert p.n_images == 1
    assert "Camera views: image 1 = camera 1, camera 2: no frame." in p.user
    assert [c["type"] for c in hf_messages(p)[1]["content"]] == ["image", "text"]
    none = build_prompt(make_obs(states["camera-down"], images=(None, None)))
    assert none.n_images == 0
    assert "Camera views: camera 1: no frame, camera 2: no frame." in none.user
