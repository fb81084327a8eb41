"""Grammar-constrained decoding with xgrammar, for Hugging Face ``generate``.

:class:`GrammarCache` compiles the triplet grammar of :mod:`medvla_policy.model.grammar` once per
set of admitted function names (so ``state`` mode compiles one grammar per distinct F(s_t), and
``syntax`` mode one in all). :class:`GrammarLogitsProcessor` masks, at every decoding step,
the tokens the grammar does not allow; it works on CPU and CUDA.

This module imports torch, transformers and xgrammar at import time; import it lazily.

Example:
    >>> cache = GrammarCache.from_tokenizer(
    ...     tokenizer, vocab_size=512, stop_token_ids=[2])  # doctest: +SKIP
    >>> grammar = cache.get({"E_STOP", "INSERT"})  # doctest: +SKIP
    >>> masker = GrammarLogitsProcessor(grammar, stop_token_ids=[2])  # doctest: +SKIP
"""

from __future__ import annotations

import importlib.util
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from medvla_policy.model.grammar import TripletBounds, triplet_ebnf
from medvla_policy.model.stack import prepare
from medvla_safety.errors import MissingDependencyError

prepare()  # before torch loads triton (see medvla_policy.model.stack)

try:
    import torch
    import xgrammar as xgr
    from transformers import LogitsProcessor
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise MissingDependencyError("constrained decoding", "vlm", exc.name or "xgrammar") from exc

__all__ = [
    "CacheInfo",
    "GrammarCache",
    "GrammarLogitsProcessor",
    "GrammarRefusal",
    "GreedyGrammarChooser",
    "grammar_decoding",
]


@dataclass(frozen=True)
class CacheInfo:
    """How a :class:`GrammarCache` has been used.

    Attributes:
        hits: Lookups served from the cache.
        misses: Lookups that compiled a grammar.
        size: Grammars held.
    """

    hits: int
    misses: int
    size: int


class GrammarCache:
    """Compiled triplet grammars for one tokenizer, keyed by the set of admitted names.

    Args:
        tokenizer_info: xgrammar's view of the tokenizer (vocabulary size = the model's logits).
        bounds: The think/answer length bounds compiled into every grammar.
        max_threads: Compiler threads.
    """

    def __init__(
        self,
        tokenizer_info: xgr.TokenizerInfo,
        bounds: TripletBounds | None = None,
        *,
        max_threads: int = 1,
    ) -> None:
        self.tokenizer_info = tokenizer_info
        self.bounds = bounds or TripletBounds()
        self._compiler = xgr.GrammarCompiler(tokenizer_info, max_threads=max_threads)
        self._compiled: dict[frozenset[str], xgr.CompiledGrammar] = {}
        self._lock = threading.Lock()
        self._hits = 0
        self._misses = 0

    @classmethod
    def from_tokenizer(
        cls,
        tokenizer: Any,
        *,
        vocab_size: int,
        stop_token_ids: Sequence[int],
        bounds: TripletBounds | None = None,
        max_threads: int = 1,
    ) -> GrammarCache:
        """Build the cache for a Hugging Face tokenizer.

        Args:
            tokenizer: The model's tokenizer.
            vocab_size: The width of the model's logits (may exceed the tokenizer's vocabulary).
            stop_token_ids: The tokens that end generation (the grammar ends with one of them).
            bounds: The think/answer bounds.
            max_threads: Compiler threads.
        """
        info = xgr.TokenizerInfo.from_huggingface(
            tokenizer, vocab_size=vocab_size, stop_token_ids=list(stop_token_ids)
        )
        return cls(info, bounds, max_threads=max_threads)

    def get(self, functions: Iterable[str]) -> xgr.CompiledGrammar:
        """The compiled grammar admitting exactly ``functions`` (compiled on first use).

        Raises:
            ValueError: When ``functions`` is empty.
        """
        key = frozenset(functions)
        with self._lock:
            hit = self._compiled.get(key)
            if hit is not None:
                self._hits += 1
                return hit
            compiled = self._compiler.compile_grammar(triplet_ebnf(key, self.bounds))
            self._compiled[key] = compiled
            self._misses += 1
            return compiled

    def warm(self) -> float:
        """Compile the think/answer rules ahead of the first decision; returns seconds taken.

        The bounded text rules dominate compile time with a large vocabulary (seconds for a
        150k-token vocabulary); xgrammar keeps compiled rules, so every later grammar (any
        set of names) compiles in milliseconds.
        """
        start = time.perf_counter()
        self._compiler.compile_grammar(triplet_ebnf(["WARM_UP"], self.bounds))
        return time.perf_counter() - start

    def info(self) -> CacheInfo:
        """Hits, misses and size so far."""
        with self._lock:
            return CacheInfo(self._hits, self._misses, len(self._compiled))

    def __len__(self) -> int:
        return len(self._compiled)


def _has_triton() -> bool:
    try:
        return (
            importlib.util.find_spec("triton") is not None
            and sys.modules.get("triton", 0) is not None
        )
    except (ImportError, ValueError):
        return False


def _mask_backend(device: torch.device) -> Literal["cpu", "triton", "torch_native"]:
    if device.type == "cpu":
        return "cpu"
    if device.type == "cuda" and _has_triton():
        return "triton"
    return "torch_native"


class GrammarLogitsProcessor(LogitsProcessor):  # type: ignore[misc, unused-ignore]
    """Masks every token the grammar forbids; one instance per ``generate`` call, batch size 1.

    If the matcher ever refuses a sampled token (it cannot when the mask is applied, but a
    caller's other processors might change the choice), decoding is forced to stop and
    :attr:`failure` says why; the proposer then answers with an error (fail closed).

    Args:
        compiled: The compiled grammar.
        stop_token_ids: Tokens that end generation; forced after a failure.
        opening: Tokens of a forced reply opening already appended to the prompt (the ROI
            reader's readout): the grammar accepts them first.

    Raises:
        GrammarRefusal: The grammar refuses the opening.
    """

    def __init__(
        self,
        compiled: xgr.CompiledGrammar,
        *,
        stop_token_ids: Sequence[int],
        opening: Sequence[int] = (),
    ) -> None:
        self._matcher = _opened(xgr.GrammarMatcher(compiled), opening)
        self._vocab_size = int(compiled.tokenizer_info.vocab_size)
        self._bitmask = xgr.allocate_token_bitmask(1, self._vocab_size)
        self._stop = list(stop_token_ids)
        self._started = False
        self.failure: str | None = None
        self.steps = 0

    @property
    def terminated(self) -> bool:
        """Whether the grammar has accepted a complete output and its stop token."""
        return bool(self._matcher.is_terminated())

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        """Accept the token sampled last step, then mask ``scores`` for the next one."""
        if input_ids.shape[0] != 1:
            raise ValueError("GrammarLogitsProcessor handles one sequence at a time")
        if self._started and self.failure is None and not self._matcher.is_terminated():
            token = int(input_ids[0, -1])
            if not self._matcher.accept_token(token):
                self.failure = f"the grammar refused token {token} at step {self.steps}"
        self._started = True
        self.steps += 1
        if self.failure is not None or self._matcher.is_terminated():
            forced = torch.full_like(scores, float("-inf"))
            forced[:, self._stop] = 0.0
            return forced  # type: ignore[return-value]
        self._matcher.fill_next_token_bitmask(self._bitmask)
        bitmask = self._bitmask.to(scores.device, non_blocking=True)
        xgr.apply_token_bitmask_inplace(
            scores, bitmask, vocab_size=self._vocab_size, backend=_mask_backend(scores.device)
        )
        return scores


class GrammarRefusal(RuntimeError):
    """The grammar admits no token the decoder could emit (decoding stops: fail closed)."""


def _opened(matcher: xgr.GrammarMatcher, opening: Sequence[int]) -> xgr.GrammarMatcher:
    """``matcher`` after accepting a forced opening's tokens (:class:`GrammarRefusal` if not)."""
    for i, token in enumerate(opening):
        if not matcher.accept_token(int(token)):
            raise GrammarRefusal(f"the grammar refused the forced opening's token {i} ({token})")
    return matcher


class GreedyGrammarChooser:
    """Greedy decoding's choice under a grammar, one position at a time (batch size 1).

    :meth:`choose` returns what greedy ``generate`` with :class:`GrammarLogitsProcessor`
    picks from the same logits — the argmax over the tokens the grammar allows — and
    advances the matcher by it. It builds the mask only where it changes the choice: the
    unmasked argmax ``t`` is the first index holding the largest logit, so when the grammar
    accepts ``t`` every allowed token before it is strictly smaller and every one after it is
    no larger, and ``t`` is also the masked argmax (ties break alike). Only when the matcher
    refuses ``t`` is the bitmask filled and applied and the argmax taken again. Either way
    nothing is emitted that the matcher has not accepted, so every token the grammar (and,
    in ``state`` mode, F(s_t)) forbids stays unreachable.

    Used by :func:`medvla_policy.model.speculative.greedy_speculative` to verify drafts under the
    grammar; one instance per decision.

    Args:
        compiled: The compiled grammar (from :meth:`GrammarCache.get`).
        opening: Tokens of a forced reply opening already appended to the prompt: the grammar
            accepts them first (:class:`GrammarRefusal` if it does not).

    Attributes:
        steps: Positions chosen.
        masked: Positions where the unmasked argmax was refused and the mask applied.
    """

    def __init__(self, compiled: xgr.CompiledGrammar, opening: Sequence[int] = ()) -> None:
        self._matcher = _opened(xgr.GrammarMatcher(compiled), opening)
        self._vocab_size = int(compiled.tokenizer_info.vocab_size)
        self._bitmask = xgr.allocate_token_bitmask(1, self._vocab_size)
        info = compiled.tokenizer_info
        # tokens the matcher refuses outright (and logs a warning for): ask the mask instead
        self._never = frozenset(info.special_token_ids) - frozenset(info.stop_token_ids)
        self.steps = 0
        self.masked = 0

    @property
    def terminated(self) -> bool:
        """Whether the grammar has accepted a complete output and its stop token."""
        return bool(self._matcher.is_terminated())

    def choose(self, logits: torch.Tensor) -> int:
        """The greedy token for one position's ``logits`` (1-D) under the grammar; accepted.

        Raises:
            GrammarRefusal: When the grammar has ended or accepts no token of ``logits``.
        """
        if self._matcher.is_terminated():
            raise GrammarRefusal(f"the grammar has already ended (step {self.steps})")
        self.steps += 1
        top = int(logits.argmax())
        if top < self._vocab_size and top not in self._never and self._matcher.accept_token(top):
            return top
        self.masked += 1
        self._matcher.fill_next_token_bitmask(self._bitmask)
        scores = logits.detach().reshape(1, -1).to(torch.float32, copy=True)
        xgr.apply_token_bitmask_inplace(
            scores,
            self._bitmask.to(scores.device, non_blocking=True),
            vocab_size=self._vocab_size,
            backend=_mask_backend(scores.device),
        )
        top = int(scores.argmax())
        if not self._matcher.accept_token(top):
            raise GrammarRefusal(f"the grammar refused every token at step {self.steps}")
        return top


def grammar_decoding(
    compiled: xgr.CompiledGrammar,
    *,
    speculative: bool,
    stop_token_ids: Sequence[int],
    opening: Sequence[int],
    kwargs: dict[str, Any],
) -> tuple[GreedyGrammarChooser | None, GrammarLogitsProcessor | None]:
    """The grammar's hold on one decision: a chooser for speculative decoding, else a processor.

    The processor goes into ``kwargs`` (``generate``'s ``logits_processor``); either accepts
    the forced ``opening`` first.
    """
    if speculative:
        return GreedyGrammarChooser(compiled, opening=opening), None
    from transformers import LogitsProcessorList

    processor = GrammarLogitsProcessor(compiled, stop_token_ids=stop_token_ids, opening=opening)
    kwargs["logits_processor"] = LogitsProcessorList([processor])
    return None, processor
