"""Speculative greedy decoding: exactly greedy ``generate``'s tokens, in fewer forwards."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from policy.errors import ProposerOptionError
from policy.speculative import SPECULATIVE_MODEL_TYPES, NgramDrafter, greedy_speculative
from policy.train.backbones import BACKBONES


def test_the_drafter_guesses_the_most_frequent_continuation() -> None:
    d = NgramDrafter(n=2, k=4)
    assert d.draft([1, 2]) == []  # nothing seen yet
    d.learn([1, 2, 3, 4])
    d.learn([1, 2, 3, 4])
    d.learn([7, 2, 3, 9])
    assert d.draft([1, 2]) == [3, 4]  # (2, 3) -> 4 twice, -> 9 once; then nothing follows 4
    assert d.draft([5, 2], k=1) == [3]  # backs off to the last token
    assert len(d) > 0
    with pytest.raises(ValueError):
        NgramDrafter(n=0)


def _inputs(backbone: str, train_set: Path) -> tuple[Any, Any, list[int]]:
    import datasets

    from policy.train.backbones import build_backbone
    from policy.train.encode import prompt_text

    rows = datasets.load_from_disk(str(train_set / "dataset"))["train"].select(range(4))
    built = build_backbone(backbone, "1m", [r["system"] + r["user"] + r["target"] for r in rows])
    proc, row = built.processor, rows[0]
    images = [im.convert("RGB") for im in row["images"]]
    inputs = proc(text=[prompt_text(proc, row)], images=images, return_tensors="pt")
    tok = proc.tokenizer
    stops = [int(tok.convert_tokens_to_ids("<|im_end|>"))]
    return built.model.eval(), inputs, stops


@pytest.mark.parametrize(
    "backbone", sorted(b for b in BACKBONES if BACKBONES[b].model_type in SPECULATIVE_MODEL_TYPES)
)
def test_speculative_decoding_gives_generates_tokens(backbone: str, train_set: Path) -> None:
    import torch

    torch.manual_seed(0)
    model, inputs, stops = _inputs(backbone, train_set)
    n = 24
    with torch.inference_mode():
        out = model.generate(**inputs, max_new_tokens=n, do_sample=False, eos_token_id=stops)
    want = out[0, inputs["input_ids"].shape[1] :].tolist()
    prompt = inputs["input_ids"][0].tolist()

    class TwoRightThenWrong(NgramDrafter):
        """Guesses the next two tokens right, then wrong ones: every forward cuts the cache."""

        def draft(self, context: Any, k: int | None = None) -> list[int]:
            i = len(context) - len(prompt)  # n is large: the context is the prompt and the reply
            k = self.k if k is None else k
            return [*want[i : i + 2], *[(t + 1) % 50 for t in want[i + 2 : i + k]]][:k]

    perfect = NgramDrafter(n=8, k=6)
    perfect.learn([*prompt, *want])
    for drafter in (NgramDrafter(), perfect, TwoRightThenWrong(n=10_000, k=5)):
        got = greedy_speculative(model, inputs, max_new_tokens=n, stop_ids=stops, drafter=drafter)
        assert got.tokens == want
        assert got.accepted <= got.drafted
        # the cache holds exactly the prompt and the kept tokens (rejected guesses cut off)
        assert got.cached == len(prompt) + len(want) - 1
    assert got.accepted < got.drafted  # the last drafter's wrong guesses were offered
    # a stop token inside the kept guesses ends the reply there, as in generate; and budgets
    for stop_at, budget in ((5, n), (None, 1), (None, 2)):
        stop = [want[stop_at]] if stop_at is not None else stops
        with torch.inference_mode():
            ref = model.generate(
                **inputs, max_new_tokens=budget, do_sample=False, eos_token_id=stop
            )
        ref_tokens = ref[0, len(prompt) :].tolist()
        got = greedy_speculative(
            model, inputs, max_new_tokens=budget, stop_ids=stop, drafter=perfect
        )
        assert got.tokens == ref_tokens, (stop_at, budget)
    fast = greedy_speculative(model, inputs, max_new_tokens=n, stop_ids=stops, drafter=perfect)
    assert fast.forwards <= 1 + -(-n // 7)  # every guess kept: 7 tokens per forward
    assert fast.accepted == fast.drafted


@pytest.mark.slow
def test_the_proposer_decodes_speculatively_with_the_same_replies(
    train_set: Path, tmp_path: Path
) -> None:
    import dataclasses

    import datasets

    from medvla_safety.spec import load_spec
    from policy.evaluate import observation_for
    from policy.hf import HFVisionLanguageProposer
    from policy.train.run import TrainConfig, train

    result = train(
        TrainConfig(data=str(train_set), out=str(tmp_path / "m"), max_steps=12, batch_size=4,
                    lr=3e-3),
        progress=False,
    )  # fmt: skip
    spec = load_spec("electrode-implantation-v1")
    rows = datasets.load_from_disk(str(train_set / "dataset"))["test"]
    fast = HFVisionLanguageProposer(model_path=result.path, constraint="off", device="cpu")
    slow = HFVisionLanguageProposer(
        model_path=result.path, constraint="off", device="cpu", speculative="off"
    )
    assert fast.speculative and not slow.speculative
    for row in rows:
        a, b = fast.propose(observation_for(row, spec)), slow.propose(observation_for(row, spec))
        assert a.raw == b.raw and a.error is None and b.error is None
        assert a.meta["decoder"] == "speculative" and b.meta["decoder"] == "generate"
        assert a.meta["new_tokens"] == b.meta["new_tokens"]
        assert a.meta["forwards"] <= a.meta["new_tokens"]
    # a spec the registry does not know seeds no drafts: still the same reply, no error
    odd = dataclasses.replace(observation_for(rows[0], spec), spec_id="no-such-spec-v9")
    a, b = fast.propose(odd), slow.propose(odd)
    assert a.error is None and a.raw == b.raw and a.meta["decoder"] == "speculative"
    # where it cannot serve: refused when asked for, generate under auto
    with pytest.raises(ProposerOptionError, match="constraint must be off"):
        HFVisionLanguageProposer(model_path=result.path, constraint="state", speculative="ngram")
    with pytest.raises(ProposerOptionError, match="speculative"):
        HFVisionLanguageProposer(model_path=result.path, constraint="off", speculative="yes")
    auto = HFVisionLanguageProposer(model_path=result.path, constraint="state", device="cpu")
    assert not auto.speculative
    half = HFVisionLanguageProposer(
        model_path=result.path, constraint="off", device="cpu", dtype="bfloat16"
    )
    assert not half.speculative  # auto: float32 only; "ngram" would still turn it on


@pytest.mark.slow
def test_the_latency_benchmark_runs_and_finds_the_replies_identical(
    train_set: Path, tmp_path: Path
) -> None:
    import subprocess
    import sys

    from policy.train.run import TrainConfig, train

    root = Path(__file__).resolve().parents[3]
    result = train(
        TrainConfig(data=str(train_set), out=str(tmp_path / "m"), max_steps=4, batch_size=4),
        progress=False,
    )
    out = subprocess.run(
        [sys.executable, "-W", "error", str(root / "benchmarks" / "learned_latency.py"),
         "--model", str(result.path), "--data", str(train_set), "--rows", "3"],
        cwd=root, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr  # exit 1 when a reply differs
    assert "identical replies: 3/3" in out.stdout
    assert "speculative (new)" in out.stdout and "generate (old)" in out.stdout
