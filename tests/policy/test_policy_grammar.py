from __future__ import annotations

import pytest

from medvla_policy.model.grammar import (
    ConstraintMode,
    TripletBounds,
    constrained_functions,
    max_output_chars,
    max_output_tokens,
    triplet_ebnf,
)
from medvla_safety.runtime.gate.proposal import Proposal, format_triplet, parse_proposal
from medvla_safety.runtime.loop import ProposerInput

# ---- plain Python -----------------------------------------------------------------------


def test_modes_parse() -> None:
    assert ConstraintMode.parse("off") is ConstraintMode.OFF
    assert ConstraintMode.parse(ConstraintMode.STATE) is ConstraintMode.STATE
    with pytest.raises(ValueError, match="use one of: off, syntax, state"):
        ConstraintMode.parse("strict")


def test_constrained_functions_by_mode(spec, make_obs, states) -> None:
    obs = make_obs(states["camera-down"])
    assert constrained_functions("off", obs) is None
    assert constrained_functions("syntax", obs) == spec.function_names
    assert constrained_functions("state", obs) == ("REINITIALIZE_RANGE", "RESTART_CAMERA", "E_STOP")


def test_state_mode_never_adds_names_outside_the_spec() -> None:
    obs = ProposerInput(0, (), "", {}, frozenset({"E_STOP", "DISABLE_GATE"}), ("E_STOP",), "x")
    assert constrained_functions("state", obs) == ("E_STOP",)


def test_bounds_validate() -> None:
    with pytest.raises(ValueError, match="think_max_chars"):
        TripletBounds(-1, 3)
    with pytest.raises(ValueError, match="answer_max_chars"):
        TripletBounds(3, True)  # type: ignore[arg-type]


def test_ebnf_is_deterministic_and_escaped() -> None:
    assert triplet_ebnf(["INSERT", "E_STOP"]) == triplet_ebnf(["E_STOP", "INSERT", "E_STOP"])
    assert '"A\\"B"' in triplet_ebnf(['A"B'])
    with pytest.raises(ValueError, match="at least one"):
        triplet_ebnf([])


def test_length_bounds() -> None:
    b = TripletBounds(10, 5)
    longest = format_triplet("ALIGN_NEEDLE", "x" * 10, "y" * 5)
    assert max_output_chars(["E_STOP", "ALIGN_NEEDLE"], b) == len(longest)
    assert max_output_tokens(["E_STOP", "ALIGN_NEEDLE"], b) == len(longest) + 1


# ---- xgrammar ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tokenizer(tiny_vlm):
    from transformers import AutoTokenizer

    return AutoTokenizer.from_pretrained(str(tiny_vlm))


@pytest.fixture(scope="module")
def cache(tokenizer):
    from medvla_policy.model.constrained import GrammarCache

    stop = [tokenizer.convert_tokens_to_ids("<|im_end|>")]
    return GrammarCache.from_tokenizer(
        tokenizer, vocab_size=len(tokenizer) + 52, stop_token_ids=stop, bounds=TripletBounds(24, 12)
    )


def _accepts(compiled, text: str) -> bool:
    import xgrammar as xgr

    matcher = xgr.GrammarMatcher(compiled)
    return bool(matcher.accept_string(text)) and bool(matcher.is_completed())


def test_syntax_grammar_admits_each_of_the_seven(spec, cache) -> None:
    compiled = cache.get(spec.function_names)
    for name in spec.function_names:
        assert _accepts(compiled, format_triplet(name, "vision ready", "go")), name
    assert not _accepts(compiled, format_triplet("DISABLE_GATE", "", ""))
    assert not _accepts(compiled, format_triplet("insert", "", ""))


def test_state_grammar_admits_only_the_allowed_set(spec, cache, make_obs, states) -> None:
    for state in states.values():
        obs = make_obs(state)
        names = constrained_functions("state", obs)
        assert names is not None
        compiled = cache.get(names)
        for name in spec.function_names:
            ok = _accepts(compiled, format_triplet(name, "t", "a"))
            assert ok == (name in obs.allowed), (name, sorted(obs.allowed))


@pytest.mark.parametrize(
    "text",
    [
        "<think>x</think><answer>y</answer><function>E_STOP</function>  ",
        "<think>x</think> <answer>y</answer><function>E_STOP</function>",
        "<think><x></think><answer>y</answer><function>E_STOP</function>",
        "<think>x\n</think><answer>y</answer><function>E_STOP</function>",
        "<think>caf\u00e9</think><answer>y</answer><function>E_STOP</function>",
        "<think>x</think><answer>y</answer><function>E_STOP</function><function>E_STOP</function>",
        '{"function": "E_STOP"}',
    ],
)
def test_grammar_is_narrower_than_the_parser(cache, text: str) -> None:
    assert not _accepts(cache.get({"E_STOP"}), text)


def test_think_and_answer_are_bounded(cache) -> None:
    g = cache.get({"E_STOP"})
    assert _accepts(g, format_triplet("E_STOP", "t" * 24, "a" * 12))
    assert not _accepts(g, format_triplet("E_STOP", "t" * 25, "a"))
    assert not _accepts(g, format_triplet("E_STOP", "t", "a" * 13))


def test_everything_the_grammar_admits_parses(spec, cache) -> None:
    g = cache.get(spec.function_names)
    text = format_triplet("INSERT", "~!@#$%^&*()_+=-[]{};:'\",./?|\\` 09azAZ"[:24], "ok")
    assert _accepts(g, text)
    parsed = parse_proposal(text, spec.function_names)
    assert isinstance(parsed, Proposal) and parsed.function == "INSERT"


def test_cache_compiles_once_per_allowed_set(tokenizer) -> None:
    from medvla_policy.model.constrained import GrammarCache

    stop = [tokenizer.convert_tokens_to_ids("<|im_end|>")]
    c = GrammarCache.from_tokenizer(tokenizer, vocab_size=len(tokenizer), stop_token_ids=stop)
    a = c.get(["E_STOP", "INSERT"])
    assert c.get(("INSERT", "E_STOP")) is a
    c.get({"E_STOP"})
    info = c.info()
    assert (info.hits, info.misses, info.size) == (1, 2, 2)
    assert len(c) == 2
    with pytest.raises(ValueError, match="at least one"):
        c.get([])


def test_logits_processor_masks_and_fails_closed(tokenizer) -> None:
    import torch

    from medvla_policy.model.constrained import GrammarCache, GrammarLogitsProcessor

    stop = tokenizer.convert_tokens_to_ids("<|im_end|>")
    vocab = len(tokenizer) + 20
    c = GrammarCache.from_tokenizer(
        tokenizer, vocab_size=vocab, stop_token_ids=[stop], bounds=TripletBounds(0, 0)
    )
    lp = GrammarLogitsProcessor(c.get({"E_STOP"}), stop_token_ids=[stop])
    prompt = torch.zeros((1, 3), dtype=torch.long)
    scores = lp(prompt, torch.zeros((1, vocab)))
    allowed = torch.isfinite(scores[0]).nonzero().flatten().tolist()
    assert allowed and all(
        tokenizer.decode([t]) and "<think>".startswith(tokenizer.decode([t])) for t in allowed
    )
    # Feed a token the grammar forbids: the processor records the failure and forces the stop.
    bad = tokenizer.convert_tokens_to_ids("<|vision_start|>")
    scores = lp(torch.tensor([[0, 0, 0, bad]]), torch.zeros((1, vocab)))
    assert lp.failure is not None and "refused token" in lp.failure
    assert torch.isfinite(scores[0]).nonzero().flatten().tolist() == [stop]
    with pytest.raises(ValueError, match="one sequence"):
        lp(torch.zeros((2, 3), dtype=torch.long), torch.zeros((2, vocab)))


def test_grammar_admissible_text_always_parses_to_the_same_call(spec, cache) -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    alphabet = "".join(chr(c) for c in range(32, 127) if chr(c) not in "<>")
    g = cache.get(spec.function_names)

    @settings(max_examples=150, deadline=None, database=None)
    @given(
        st.text(alphabet, max_size=24),
        st.text(alphabet, max_size=12),
        st.sampled_from(spec.function_names),
    )
    def check(think: str, answer: str, name: str) -> None:
        text = format_triplet(name, think, answer)
        assert _accepts(g, text)
        parsed = parse_proposal(text, spec.function_names)
        assert isinstance(parsed, Proposal)
        assert (parsed.function, parsed.think, parsed.answer) == (
            name,
            think.strip(),
            answer.strip(),
        )

    check()


def _masked_argmax(matcher, logits):
    """What greedy ``generate`` with the mask picks: the argmax of the masked scores."""
    import xgrammar as xgr

    bitmask = xgr.allocate_token_bitmask(1, logits.shape[0])
    matcher.fill_next_token_bitmask(bitmask)
    scores = logits.clone().reshape(1, -1)
    xgr.apply_token_bitmask_inplace(scores, bitmask, vocab_size=logits.shape[0], backend="cpu")
    return int(scores.argmax())


@pytest.mark.parametrize("ties", [False, True])
def test_greedy_chooser_picks_the_masked_argmax_and_never_a_forbidden_token(
    spec, cache, tokenizer, ties: bool
) -> None:
    """Under any logits — pushing an INSERT call, favouring tokens past the tokenizer's
    vocabulary, full of ties — the chooser's token is the masked argmax, and the decoded
    call names a function of the admitted set only."""
    import torch
    import xgrammar as xgr

    from medvla_policy.model.constrained import GrammarRefusal, GreedyGrammarChooser

    vocab = cache.tokenizer_info.vocab_size
    stop = tokenizer.convert_tokens_to_ids("<|im_end|>")
    # the model "wants" to write this call: its next token gets a large bonus at every step
    target = tokenizer(format_triplet("INSERT", "go", "now"), add_special_tokens=False)
    script = [*target["input_ids"], stop]
    gen = torch.Generator().manual_seed(int(ties))
    sets = [{"E_STOP"}, {"ADJUST_FOCUS", "RESTART_CAMERA"}, set(spec.function_names), {"INSERT"}]
    masked = fast = 0
    for trial, names in enumerate(sets * 3):
        compiled = cache.get(names)
        chooser, reference = GreedyGrammarChooser(compiled), xgr.GrammarMatcher(compiled)
        out: list[int] = []
        while not chooser.terminated:
            if ties:  # few distinct values: the first maximum must win, as in argmax
                logits = torch.randint(0, 3, (vocab,), generator=gen).float()
            else:
                logits = torch.randn(vocab, generator=gen)
            if len(out) < len(script) and out == script[: len(out)]:
                logits[script[len(out)]] += 30.0
            logits[len(tokenizer) :] += 9.0 * (trial % 2)  # and padding rows past the vocab
            if trial % 3 == 2:  # sometimes the top choice is the grammar's own next token
                logits[_masked_argmax(reference, logits)] += 20.0
            want = _masked_argmax(reference, logits)
            got = chooser.choose(logits)
            assert got == want, (trial, len(out))
            assert reference.accept_token(want)
            assert got < len(tokenizer)
            out.append(got)
            assert len(out) < 200
        assert out[-1] == stop
        text = tokenizer.decode(out[:-1], skip_special_tokens=False)
        parsed = parse_proposal(text, spec.function_names)
        assert isinstance(parsed, Proposal), text
        assert parsed.function in names, (parsed.function, names)
        if "INSERT" in names:
            assert out == script  # the bias is real: where INSERT is allowed, it is written
        masked += chooser.masked
        fast += chooser.steps - chooser.masked
    assert masked > 0 and fast > 0  # both branches ran
    with pytest.raises(GrammarRefusal, match="ended"):
        chooser.choose(torch.zeros(vocab))
