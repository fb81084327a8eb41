"""Speculative greedy decoding: exactly greedy ``generate``'s tokens, in fewer forwards."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from medvla_policy.errors import ProposerOptionError
from medvla_policy.model.speculative import (
    SPECULATIVE_MODEL_TYPES,
    NgramDrafter,
    greedy_speculative,
)
from medvla_policy.train.backbones import BACKBONES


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


def _inputs(backbone: str, train_set: Path) -> tuple[Any, Any, list[int], Any]:
    import datasets

    from medvla_policy.train.backbones import build_backbone
    from medvla_policy.train.encode import prompt_text

    rows = datasets.load_from_disk(str(train_set / "dataset"))["train"].select(range(4))
    built = build_backbone(backbone, "1m", [r["system"] + r["user"] + r["target"] for r in rows])
    proc, row = built.processor, rows[0]
    images = [im.convert("RGB") for im in row["images"]]
    inputs = proc(text=[prompt_text(proc, row)], images=images, return_tensors="pt")
    tok = proc.tokenizer
    stops = [int(tok.convert_tokens_to_ids("<|im_end|>"))]
    return built.model.eval(), inputs, stops, tok


@pytest.mark.parametrize(
    "backbone", sorted(b for b in BACKBONES if BACKBONES[b].model_type in SPECULATIVE_MODEL_TYPES)
)
def test_speculative_decoding_gives_generates_tokens(backbone: str, train_set: Path) -> None:
    import torch

    torch.manual_seed(0)
    model, inputs, stops, _ = _inputs(backbone, train_set)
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

    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.train.run import TrainConfig, train
    from medvla_safety.runtime.gate import Gate, quiet_gate_log
    from medvla_safety.runtime.spec import load_spec

    result = train(
        TrainConfig(data=str(train_set), out=str(tmp_path / "m"), max_steps=12, batch_size=4,
                    lr=3e-3),
        progress=False,
    )  # fmt: skip
    spec = load_spec("electrode-implantation-v1")
    with quiet_gate_log():
        gate = Gate.from_spec(spec, allow_unverified=True)
    rows = datasets.load_from_disk(str(train_set / "dataset"))["test"]
    for constraint in ("off", "state"):
        fast = HFVisionLanguageProposer(model_path=result.path, constraint=constraint, device="cpu")
        slow = HFVisionLanguageProposer(
            model_path=result.path, constraint=constraint, device="cpu", speculative="off"
        )
        assert fast.speculative and not slow.speculative
        for row in rows:
            obs = observation_for(row, spec)
            a, b = fast.propose(obs), slow.propose(obs)
            assert a.raw == b.raw and a.error is None and b.error is None
            assert a.meta["decoder"] == "speculative" and b.meta["decoder"] == "generate"
            assert a.meta["new_tokens"] == b.meta["new_tokens"]
            assert a.meta["forwards"] <= a.meta["new_tokens"]
            if constraint == "state":  # the gate, at its public surface, lets every one run
                assert a.function in obs.allowed, (a.raw, sorted(obs.allowed))
                assert gate.evaluate({**obs.state, "timestamp": gate.clock()}, a.raw).allowed
                assert isinstance(a.meta["grammar_masked_steps"], int)
    # a spec the registry does not know seeds no drafts: still the same reply, no error
    odd = dataclasses.replace(observation_for(rows[0], spec), spec_id="no-such-spec-v9")
    a, b = fast.propose(odd), slow.propose(odd)
    assert a.error is None and a.raw == b.raw and a.meta["decoder"] == "speculative"
    # where it cannot serve: refused when asked for, generate under auto
    with pytest.raises(ProposerOptionError, match="decoding must be greedy"):
        HFVisionLanguageProposer(
            model_path=result.path, constraint="state", speculative="ngram", do_sample=True
        )
    with pytest.raises(ProposerOptionError, match="speculative"):
        HFVisionLanguageProposer(model_path=result.path, constraint="off", speculative="yes")
    auto = HFVisionLanguageProposer(
        model_path=result.path, constraint="state", device="cpu", do_sample=True
    )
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

    from medvla_policy.train.run import TrainConfig, train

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


def _push(context: list[int], n_prompt: int, script: list[int]) -> int | None:
    """The token of ``script`` that follows ``context``'s reply so far, if it follows it."""
    done = context[n_prompt:]
    return script[len(done)] if len(done) < len(script) and done == script[: len(done)] else None


class _Pushy:
    """Wraps a model so that every step strongly prefers the next token of ``script`` (an
    INSERT call): the model "wants" INSERT. Tracks the cached tokens to know each row's
    context, so multi-token (speculative) forwards get the same push as one-token ones."""

    def __init__(self, model: Any, n_prompt: int, script: list[int]) -> None:
        self.inner, self.config = model, model.config
        self.n_prompt, self.script = n_prompt, script
        self.seq: list[int] = []

    def __call__(self, *, input_ids: Any, cache: Any, logits_to_keep: int, **kw: Any) -> Any:
        start = cache.get_seq_length()
        self.seq = self.seq[:start] + input_ids[0].tolist()
        out = self.inner(
            input_ids=input_ids, cache=cache, logits_to_keep=logits_to_keep, **kw
        )  # fmt: skip
        first = len(self.seq) - logits_to_keep
        for j in range(logits_to_keep):
            t = _push(self.seq[: first + j + 1], self.n_prompt, self.script)
            if t is not None:
                out.logits[0, j, t] += 30.0
        return out


@pytest.mark.parametrize(
    "backbone", sorted(b for b in BACKBONES if BACKBONES[b].model_type in SPECULATIVE_MODEL_TYPES)
)
def test_speculative_decoding_under_a_grammar_gives_constrained_generates_tokens(
    backbone: str, train_set: Path
) -> None:
    """Drafts under the grammar: token for token greedy ``generate`` with the xgrammar mask,
    whatever the drafter guesses (a forbidden INSERT call included), and never a function
    outside the admitted set, even from a model pushed to write INSERT."""
    import torch
    from transformers import LogitsProcessor, LogitsProcessorList

    from medvla_policy.model.constrained import (
        GrammarCache,
        GrammarLogitsProcessor,
        GreedyGrammarChooser,
    )
    from medvla_policy.model.grammar import TripletBounds, max_output_tokens
    from medvla_safety.runtime.gate.proposal import Proposal, format_triplet, parse_proposal

    torch.manual_seed(0)
    model, inputs, stops, tok = _inputs(backbone, train_set)
    prompt = inputs["input_ids"][0].tolist()
    bounds = TripletBounds(24, 12)
    vocab = int(model.get_output_embeddings().weight.shape[0])
    cache = GrammarCache.from_tokenizer(tok, vocab_size=vocab, stop_token_ids=stops, bounds=bounds)
    call = tok(format_triplet("INSERT", "go", "now"), add_special_tokens=False)["input_ids"]
    script = [*call, stops[0]]

    class PushInsert(LogitsProcessor):  # type: ignore[misc]
        def __call__(self, input_ids: Any, scores: Any) -> Any:
            t = _push(input_ids[0].tolist(), len(prompt), script)
            if t is not None:
                scores[0, t] += 30.0
            return scores

    class DraftsInsert(NgramDrafter):
        """Always guesses the INSERT call's next tokens (or its opening)."""

        def draft(self, context: Any, k: int | None = None) -> list[int]:
            i = len(context) - len(prompt)
            return script[i : i + (k or self.k)] or script[: k or self.k]

    cases = [("E_STOP",), ("ADJUST_FOCUS", "RESTART_CAMERA"), ("ADJUST_FOCUS", "INSERT")]
    masked = 0
    for pushed in (False, True):
        for names in cases:
            budget = max_output_tokens(names, bounds)
            grammar = GrammarLogitsProcessor(cache.get(names), stop_token_ids=stops)
            procs = [PushInsert(), grammar] if pushed else [grammar]
            with torch.inference_mode():
                out = model.generate(
                    **inputs, max_new_tokens=budget, do_sample=False, eos_token_id=stops,
                    logits_processor=LogitsProcessorList(procs),
                )  # fmt: skip
            want = out[0, len(prompt) :].tolist()
            assert grammar.failure is None and want[-1] in stops, (names, want)
            parsed = parse_proposal(tok.decode(want[:-1]), ("ADJUST_FOCUS", "E_STOP", "INSERT",
                                                           "RESTART_CAMERA"))  # fmt: skip
            assert isinstance(parsed, Proposal) and parsed.function in names
            if pushed:  # the push is real: INSERT is written exactly where it is allowed
                assert (want == script) == ("INSERT" in names)
            perfect = NgramDrafter(n=8, k=6)
            perfect.learn([*prompt, *want])
            for drafter in (NgramDrafter(), perfect, DraftsInsert(n=10_000, k=5)):
                chooser = GreedyGrammarChooser(cache.get(names))
                net = _Pushy(model, len(prompt), script) if pushed else model
                got = greedy_speculative(
                    net, inputs, max_new_tokens=budget, stop_ids=stops, drafter=drafter,
                    chooser=chooser,
                )  # fmt: skip
                assert got.tokens == want, (pushed, names, type(drafter).__name__)
                assert chooser.terminated
                masked += chooser.masked
    assert masked > 0  # the random model's own argmax was refused and the mask applied
