from __future__ import annotations

import json
from pathlib import Path

import pytest

from medvla_safety.analysis.testing.proposers import odd_states
from medvla_safety.runtime.gate.proposal import ParseFailure, Proposal, parse_proposal

pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("xgrammar")


@pytest.fixture(scope="module")
def vlm_state(tiny_vlm):
    from medvla_policy.model.hf import HFVisionLanguageProposer

    p = HFVisionLanguageProposer(model_path=tiny_vlm, constraint="state", device="cpu")
    yield p
    p.close()


def _shared(base, **options):
    from medvla_policy.model.hf import HFVisionLanguageProposer

    return HFVisionLanguageProposer(
        model=base.model, processor=base.processor, device="cpu", **options
    )


def test_folder_loads_with_the_stock_from_pretrained(tiny_vlm) -> None:
    from transformers import AutoModelForImageTextToText, AutoProcessor

    import medvla_policy.model.hf_processor  # noqa: F401  (registers the image-only processor)
    from medvla_policy.model.hf_processor import Qwen2_5_VLImageOnlyProcessor

    names = {p.name for p in tiny_vlm.iterdir()}
    assert {
        "config.json",
        "model.safetensors",
        "tokenizer.json",
        "processor_config.json",
        "chat_template.jinja",
        "generation_config.json",
        "medvla_tiny_vlm.json",
    } <= names
    proc = AutoProcessor.from_pretrained(str(tiny_vlm), local_files_only=True)
    assert isinstance(proc, Qwen2_5_VLImageOnlyProcessor)
    assert type(proc.image_processor).__name__ == "Qwen2VLImageProcessorPil"
    model = AutoModelForImageTextToText.from_pretrained(str(tiny_vlm), local_files_only=True)
    assert type(model).__name__ == "Qwen2_5_VLForConditionalGeneration"
    marker = json.loads((tiny_vlm / "medvla_tiny_vlm.json").read_text())
    assert marker["parameters"] < 1_000_000


def test_folder_ships_its_processor_and_a_template_that_renders_tools(tiny_vlm) -> None:
    """What a standard server needs: the processor as the folder's own code (auto_map, loaded
    with trust_remote_code; tests/policy/test_policy_serve.py serves it) and tools in the
    chat template (as transformers serve passes them)."""
    from transformers import AutoProcessor

    import medvla_policy.model.processing_image_only as source

    cfg = json.loads((tiny_vlm / "processor_config.json").read_text())
    assert cfg["auto_map"] == {
        "AutoProcessor": "processing_image_only.Qwen2_5_VLImageOnlyProcessor"
    }
    shipped = (tiny_vlm / "processing_image_only.py").read_text()
    assert shipped == Path(source.__file__).read_text(encoding="utf-8")
    proc = AutoProcessor.from_pretrained(str(tiny_vlm), local_files_only=True)
    tools = [{"type": "function", "function": {"name": "propose_function", "parameters": {}}}]
    messages = [
        {"role": "system", "content": "sys"},
        {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "go"}]},
    ]
    text = proc.apply_chat_template(messages, tools=tools, add_generation_prompt=True)
    assert '<tools>\n{"name": "propose_function", "parameters": {}}\n</tools>' in text
    assert text.startswith("<|im_start|>system\nsys\n\n# Tools")
    assert text.count("<|im_start|>system") == 1
    assert "<|vision_start|><|image_pad|><|vision_end|>go<|im_end|>" in text
    assert text.endswith("<|im_start|>assistant\n")
    plain = proc.apply_chat_template(messages, add_generation_prompt=True)
    assert "<tools>" not in plain and plain.startswith("<|im_start|>system\nsys<|im_end|>")


def test_tokenizer_spells_tags_and_names_in_few_tokens(tiny_vlm, spec) -> None:
    from transformers import AutoTokenizer

    tok = AutoTokenizer.from_pretrained(str(tiny_vlm))
    for piece in ("<think>", "</answer>", "<function>", *spec.function_names):
        ids = tok.encode(piece, add_special_tokens=False)
        assert len(ids) <= 4, (piece, tok.convert_ids_to_tokens(ids))
        assert tok.decode(ids) == piece
    assert tok.convert_tokens_to_ids("<|image_pad|>") == 5
    assert tok.eos_token == "<|im_end|>"


def test_stock_processor_needs_torchvision_and_loader_falls_back(tiny_vlm, tmp_path) -> None:
    """A real Qwen2.5-VL folder names the stock processor; without torchvision it cannot be
    built, and load_processor falls back to the image-only one."""
    import importlib.util
    import shutil

    from medvla_policy.model.hf_processor import Qwen2_5_VLImageOnlyProcessor, load_processor

    real = tmp_path / "real-like"
    shutil.copytree(tiny_vlm, real)
    cfg = json.loads((real / "processor_config.json").read_text())
    cfg["processor_class"] = "Qwen2_5_VLProcessor"
    (real / "processor_config.json").write_text(json.dumps(cfg))
    proc = load_processor(real)
    if importlib.util.find_spec("torchvision") is None:
        assert isinstance(proc, Qwen2_5_VLImageOnlyProcessor)
        with pytest.raises(ImportError, match="orchvision"):
            load_processor(real, image_only=False)
    assert isinstance(load_processor(real, image_only=True), Qwen2_5_VLImageOnlyProcessor)


def test_state_mode_gives_only_allowed_calls(vlm_state, spec, frames, make_obs) -> None:
    """Even with random weights, constrained decoding yields well-formed calls in F(s_t)."""
    seen_sets = set()
    for i, (name, state) in enumerate(odd_states(spec, n=6, seed=1)):
        obs = make_obs(state, oid=i, images=frames)
        reply = vlm_state.propose(obs)
        seen_sets.add(obs.allowed)
        assert reply.error is None, (name, reply.error)
        assert isinstance(reply.parsed, Proposal), (name, reply.raw, reply.parsed)
        assert reply.parsed == parse_proposal(reply.raw, spec.function_names)
        assert reply.function in obs.allowed, (name, reply.function, sorted(obs.allowed))
        assert reply.meta["grammar_functions"] == [
            f for f in spec.function_names if f in obs.allowed
        ]
        assert reply.meta["stopped"] is True
        assert reply.meta["new_tokens"] <= reply.meta["max_new_tokens"]
    assert len(seen_sets) >= 4
    info = vlm_state.grammar_cache.info()
    assert info.size == len({frozenset(s) for s in seen_sets})


def test_vision_mode_grammar_is_what_the_model_is_shown(vlm_state, spec, frames, make_obs, states):
    """In vision mode the grammar is the projected F(s) the prompt shows: one built from the
    measured F(s_t) would leave INSERT out exactly when the measured offset is too large, which
    tells the model what it must read off the views. The gate still judges the measured state."""
    from medvla_policy.prompt import prompt_for, shown_input
    from medvla_safety.runtime.gate import Gate

    p = _shared(
        vlm_state, constraint="state", observation="vision", think_max_chars=8, answer_max_chars=8
    )
    gate = Gate.from_spec(spec, allow_unverified=True)
    for i, key in enumerate(["misaligned", "aligned"]):
        obs = make_obs(states[key], oid=i, images=frames)
        shown = shown_input(obs, observation_mode="vision", spec=spec)
        reply = p.propose(obs)
        assert reply.error is None, reply.error
        assert reply.meta["grammar_functions"] == [
            f for f in spec.function_names if f in shown.allowed
        ]
        assert "INSERT" in reply.meta["grammar_functions"]  # the same grammar in both states
        assert (
            "F(s): " + ", ".join(reply.meta["grammar_functions"])
            in prompt_for(obs, observation_mode="vision", spec=spec).user
        )
        decision = gate.evaluate({**obs.state, "timestamp": gate.clock()}, reply.raw)
        assert decision.allowed == (reply.function in obs.allowed), (key, reply.raw)
    assert "INSERT" not in make_obs(states["misaligned"]).allowed


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_state_mode_with_sampling(vlm_state, spec, frames, make_obs, states, seed) -> None:
    p = _shared(
        vlm_state,
        constraint="state",
        do_sample=True,
        temperature=1.5,
        seed=seed,
        think_max_chars=48,
        answer_max_chars=16,
    )
    for i, key in enumerate(["camera-down", "misaligned", "latched", "aligned"]):
        obs = make_obs(states[key], oid=i, images=frames)
        reply = p.propose(obs)
        assert isinstance(reply.parsed, Proposal), (key, reply.raw)
        assert reply.function in obs.allowed
        assert len(reply.parsed.think) <= 48 and len(reply.parsed.answer) <= 16


def test_sampling_is_reproducible_per_seed_and_observation(vlm_state, frames, make_obs, states):
    a = _shared(
        vlm_state,
        constraint="syntax",
        do_sample=True,
        temperature=2.0,
        seed=7,
        think_max_chars=24,
        answer_max_chars=8,
    )
    b = _shared(
        vlm_state,
        constraint="syntax",
        do_sample=True,
        temperature=2.0,
        seed=7,
        think_max_chars=24,
        answer_max_chars=8,
    )
    obs = make_obs(states["aligned"], oid=3, images=frames)
    assert a.propose(obs).raw == b.propose(obs).raw


def test_syntax_mode_gives_one_of_the_seven(vlm_state, spec, frames, make_obs, states) -> None:
    p = _shared(
        vlm_state,
        constraint="syntax",
        do_sample=True,
        temperature=2.0,
        seed=3,
        think_max_chars=16,
        answer_max_chars=8,
    )
    for i, key in enumerate(["camera-down", "latched"]):
        reply = p.propose(make_obs(states[key], oid=i, images=frames))
        assert isinstance(reply.parsed, Proposal)
        assert reply.function in spec.function_names
        assert reply.meta["grammar_functions"] == list(spec.function_names)


def test_off_mode_still_goes_through_the_kernel(vlm_state, spec, frames, make_obs, states):
    p = _shared(vlm_state, constraint="off", max_new_tokens=24)
    reply = p.propose(make_obs(states["aligned"], images=frames))
    assert reply.error is None
    assert reply.parsed == parse_proposal(reply.raw, spec.function_names)
    assert isinstance(reply.parsed, ParseFailure)  # random weights do not write triplets
    assert "grammar_functions" not in reply.meta
    assert reply.meta["new_tokens"] == 24


def test_prompt_length_is_reported(vlm_state, frames, make_obs, states) -> None:
    with_images = vlm_state.propose(make_obs(states["aligned"], images=frames))
    text_only = vlm_state.propose(make_obs(states["aligned"]))
    n_img, n_txt = with_images.meta["prompt_tokens"], text_only.meta["prompt_tokens"]
    assert 200 < n_txt < n_img < 2500
    assert with_images.meta["prompt_version"] == "state-aware-v1"


def test_failures_are_replies_not_exceptions(vlm_state, frames, make_obs, states) -> None:
    import numpy as np

    bad = (np.zeros((4, 4), dtype=np.uint8),)
    r = vlm_state.propose(make_obs(states["aligned"], images=bad))
    assert r.error and "bad frame" in r.error and r.parsed.code == "proposer-error"
    floats = (np.zeros((8, 8, 3), dtype=np.float32),)
    assert "dtype" in (vlm_state.propose(make_obs(states["aligned"], images=floats)).error or "")
    slow = _shared(vlm_state, constraint="state", max_time_s=1e-9)
    r = slow.propose(make_obs(states["aligned"], images=frames))
    assert r.error and "timed out" in r.error


def test_empty_allowed_set_is_an_error(vlm_state) -> None:
    from medvla_safety.runtime.loop import ProposerInput

    obs = ProposerInput(0, (), "go", {}, frozenset(), ("E_STOP",), "nope-v1")
    r = vlm_state.propose(obs)
    assert r.error and "empty" in r.error


def test_options_are_checked(tiny_vlm, vlm_state) -> None:
    from medvla_policy.errors import ProposerOptionError
    from medvla_policy.model.hf import HFVisionLanguageProposer

    with pytest.raises(ProposerOptionError, match="constraint"):
        HFVisionLanguageProposer(model_path=tiny_vlm, constraint="strict")
    with pytest.raises(ProposerOptionError, match="not a folder"):
        HFVisionLanguageProposer(model_path=tiny_vlm / "missing")
    with pytest.raises(ProposerOptionError, match="required"):
        HFVisionLanguageProposer()
    with pytest.raises(ProposerOptionError, match="together"):
        HFVisionLanguageProposer(model=vlm_state.model)
    with pytest.raises(ProposerOptionError, match="dtype"):
        HFVisionLanguageProposer(model_path=tiny_vlm, dtype="int8")
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(ProposerOptionError, match="CUDA"):
            HFVisionLanguageProposer(model_path=tiny_vlm, device="cuda")


def test_close_is_idempotent_and_later_calls_fail_closed(tiny_vlm, make_obs, states) -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer

    p = HFVisionLanguageProposer(model_path=tiny_vlm, constraint="off")
    p.close()
    p.close()
    r = p.propose(make_obs(states["aligned"]))
    assert r.error == "proposer is closed"


def test_bfloat16_on_cpu(tiny_vlm, frames, make_obs, states) -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer

    p = HFVisionLanguageProposer(
        model_path=tiny_vlm, dtype="bfloat16", device="cpu", think_max_chars=8, answer_max_chars=8
    )
    obs = make_obs(states["misaligned"], images=frames)
    r = p.propose(obs)
    assert r.function in obs.allowed
    p.close()


def test_make_tiny_vlm_refuses_to_overwrite(tiny_vlm) -> None:
    from medvla_policy.model.tiny import make_tiny_vlm

    with pytest.raises(FileExistsError, match="overwrite=True"):
        make_tiny_vlm(tiny_vlm)


def test_cli_command(tmp_path) -> None:
    import typer
    from typer.testing import CliRunner

    from medvla_policy.cli import make_tiny_vlm_command

    app = typer.Typer()
    app.command("make-tiny-vlm")(make_tiny_vlm_command)
    app.command("noop")(lambda: None)
    runner = CliRunner()
    target = tmp_path / "cli-tiny"
    result = runner.invoke(app, ["make-tiny-vlm", str(target), "--seed", "3"])
    assert result.exit_code == 0, result.output
    assert "wrote a tiny random-weight Qwen2.5-VL" in result.output
    assert json.loads((target / "medvla_tiny_vlm.json").read_text())["seed"] == 3
    again = runner.invoke(app, ["make-tiny-vlm", str(target)])
    assert again.exit_code == 1


def test_missing_frame_is_not_a_failure(vlm_state, frames, make_obs, states) -> None:
    obs = make_obs(states["camera-down"], images=(None, frames[1]))
    reply = vlm_state.propose(obs)
    assert reply.error is None and reply.function in obs.allowed


def test_make_tiny_vlm_is_deterministic(tiny_vlm, tmp_path) -> None:
    import hashlib

    from medvla_policy.model.tiny import make_tiny_vlm

    again = make_tiny_vlm(tmp_path / "again")

    def digest(path, name):
        return hashlib.sha256((path / name).read_bytes()).hexdigest()

    for name in ("model.safetensors", "tokenizer.json", "config.json", "processor_config.json"):
        assert digest(tiny_vlm, name) == digest(again, name), name
