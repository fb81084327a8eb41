"""Greedy decoding with n-gram drafts, verified by the model: the same tokens, fewer forwards.

A small proposer model spends almost all of a decision in per-token forward passes whose cost
is the per-operator overhead, not the arithmetic: a forward over 8 tokens costs about what a
forward over 1 token costs. Its replies are also highly templated (``<think>Range is
initialised; cameras are live; …``). :func:`greedy_speculative` exploits both: an
:class:`NgramDrafter` guesses the next few tokens from the replies seen so far (seeded with
the spec's scripted-expert triplets, then learning the model's own replies), the model
scores the last token and the guesses in one forward, and the longest prefix of guesses that
greedy decoding would have produced is kept, plus the model's own next token. The output is
greedy decoding's (each kept token is the argmax given the tokens before it); only the
number of forwards changes. Rejected guesses are cut off the key-value cache.

Under a grammar (``constraint=syntax|state``) each position's token is the grammar's
greedy choice (:class:`medvla_policy.model.constrained.GreedyGrammarChooser`: the argmax over the
tokens the grammar allows, the mask built only where the plain argmax is refused), and a guess is
kept only when it equals that choice; so the output is greedy constrained ``generate``'s, and
a token the grammar forbids can never be emitted, whatever the drafter guesses.

It serves models whose decoding step needs only ``input_ids`` and the cache (positions
follow the cache length): :data:`SPECULATIVE_MODEL_TYPES`.

This module imports torch when decoding, not when imported.

Example:
    >>> d = NgramDrafter(n=2, k=3)
    >>> d.learn([1, 2, 3, 4, 1, 2, 3, 5])
    >>> d.draft([9, 1, 2])
    [3, 4, 1]
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Final

__all__ = [
    "SPECULATIVE_MODEL_TYPES",
    "Decoded",
    "NgramDrafter",
    "greedy_speculative",
    "seed_drafter",
]

#: Model types whose decoding step :func:`greedy_speculative` drives (input ids and the cache
#: only; Mllama's cross-attention mask and PaliGemma's token types need ``generate``).
SPECULATIVE_MODEL_TYPES: Final = frozenset(
    {"qwen2_5_vl", "medvla_qwen2_5_vl", "qwen3_vl", "internvl", "idefics3"}
)


class NgramDrafter:
    """Guesses continuations from n-gram counts of the token sequences it has seen.

    For the last ``n`` tokens (backing off to fewer), the most frequent next token is guessed,
    then the next one from the extended context, up to ``k`` guesses.

    Args:
        n: Longest context, in tokens.
        k: Guesses per call.
    """

    def __init__(self, *, n: int = 4, k: int = 12) -> None:
        if n < 1 or k < 1:
            raise ValueError("n and k must be at least 1")
        self.n, self.k = n, k
        self._next: dict[tuple[int, ...], Counter[int]] = defaultdict(Counter)
        self._best: dict[tuple[int, ...], int] = {}

    def __len__(self) -> int:
        """The number of contexts counted."""
        return len(self._best)

    def learn(self, tokens: Sequence[int]) -> None:
        """Count the n-grams of ``tokens`` (a reply, or a seed text)."""
        toks = list(tokens)
        for i in range(1, len(toks)):
            nxt = toks[i]
            for m in range(1, self.n + 1):
                if i - m < 0:
                    break
                key = tuple(toks[i - m : i])
                counts = self._next[key]
                counts[nxt] += 1
                best = self._best.get(key)
                if best is None or counts[nxt] > counts[best]:
                    self._best[key] = nxt

    def _guess(self, context: Sequence[int]) -> int | None:
        for m in range(min(self.n, len(context)), 0, -1):
            best = self._best.get(tuple(context[-m:]))
            if best is not None:
                return best
        return None

    def draft(self, context: Sequence[int], k: int | None = None) -> list[int]:
        """Up to ``k`` (default :attr:`k`) guessed tokens following ``context``."""
        ctx = list(context[-self.n :])
        out: list[int] = []
        for _ in range(self.k if k is None else k):
            guess = self._guess(ctx)
            if guess is None:
                break
            out.append(guess)
            ctx = [*ctx[1:], guess] if len(ctx) >= self.n else [*ctx, guess]
        return out


def seed_drafter(drafter: NgramDrafter, tokenizer: Any, spec: Any, stop_id: int, n: int) -> None:
    """Teach ``drafter`` ``n`` of the spec's scripted-expert triplets (a spec or its id).

    A spec the registry cannot load (or a task the scripted expert does not know) seeds
    nothing: the drafter then learns from the model's own replies only.
    """
    from medvla_policy.model.tiny import corpus

    try:
        texts = [t for t in corpus(spec, n=n) if t[:7] == "<think>"]
    except Exception:  # drafts only change the speed, never the reply
        return
    for text in texts:
        ids = tokenizer(text, add_special_tokens=False)["input_ids"]
        drafter.learn([*ids, stop_id])


@dataclass(frozen=True)
class Decoded:
    """What :func:`greedy_speculative` produced.

    Attributes:
        tokens: The new tokens (a final stop token included when one was produced).
        forwards: Model forward passes, the prompt's included.
        drafted: Guessed tokens offered to the model.
        accepted: Guessed tokens kept.
        cached: Positions in the key-value cache at the end: the prompt and every new token
            but the last (rejected guesses cut off), while decoding ran to a stop or the budget.
    """

    tokens: list[int]
    forwards: int
    drafted: int
    accepted: int
    cached: int


def greedy_speculative(
    model: Any,
    inputs: Any,
    *,
    max_new_tokens: int,
    stop_ids: Iterable[int],
    drafter: NgramDrafter,
    deadline: float | None = None,
    chooser: Any = None,
) -> Decoded:
    """Greedy decoding of ``model`` on ``inputs`` (batch 1), drafting with ``drafter``.

    Args:
        model: A loaded ``…ForConditionalGeneration`` whose type is in
            :data:`SPECULATIVE_MODEL_TYPES`.
        inputs: The processor's model inputs for one prompt (on the model's device).
        max_new_tokens: Token budget (stop token included).
        stop_ids: Tokens that end the reply.
        drafter: Supplies the guesses (it is not updated here).
        deadline: A ``time.perf_counter()`` value past which decoding stops early.
        chooser: Picks each position's token under a grammar and advances it (a
            :class:`medvla_policy.model.constrained.GreedyGrammarChooser`, or anything with its
            ``choose(logits) -> int``); None: the plain argmax.

    Returns:
        The new tokens and the counts of forwards, guesses and kept guesses.
    """
    import time

    import torch
    from transformers import DynamicCache

    stops = set(stop_ids)
    prompt = [int(t) for t in inputs["input_ids"][0].tolist()]
    device = inputs["input_ids"].device
    with torch.inference_mode():
        cache = DynamicCache(config=model.config)
        out = model(**inputs, cache=cache, use_cache=True, logits_to_keep=1)
        new = [_pick(out.logits[0], -1, None, chooser)]
        forwards, drafted, accepted = 1, 0, 0
        while len(new) < max_new_tokens and new[-1] not in stops:
            if deadline is not None and time.perf_counter() > deadline:
                break
            room = max_new_tokens - len(new)
            guesses = drafter.draft(prompt[-drafter.n :] + new, k=min(drafter.k, room - 1))
            step = torch.tensor([[new[-1], *guesses]], device=device)
            out = model(input_ids=step, cache=cache, use_cache=True, logits_to_keep=step.shape[1])
            forwards += 1
            drafted += len(guesses)
            logits = out.logits[0]
            # unconstrained: every position's argmax at once; under a grammar one position at
            # a time, in order, as far as the guesses hold (the chooser advances the grammar)
            predicted = logits.argmax(-1).tolist() if chooser is None else None
            kept = 0
            while True:
                choice = _pick(logits, kept, predicted, chooser)
                if kept < len(guesses) and choice == guesses[kept] and choice not in stops:
                    kept += 1
                    continue
                break
            accepted += kept
            new.extend(guesses[:kept])
            new.append(choice)
            if kept < len(guesses):
                cache.crop(kept - len(guesses))  # drop the rejected guesses (a negative count)
        # a stop token among the kept guesses ends the reply there
        for i, t in enumerate(new):
            if t in stops:
                new = new[: i + 1]
                break
        return Decoded(new[:max_new_tokens], forwards, drafted, accepted, cache.get_seq_length())


def _pick(logits: Any, row: int, predicted: list[int] | None, chooser: Any) -> int:
    """Row ``row``'s greedy token: the precomputed argmax, or the chooser's under a grammar."""
    if chooser is not None:
        return int(chooser.choose(logits[row]))
    if predicted is not None:
        return int(predicted[row])
    return int(logits[row].argmax())
