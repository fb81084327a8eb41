"""What a proposer is shown and how it answers: the protocol between the loop and a model.

A :class:`Proposer` (``policy/``) is shown a :class:`ProposerInput` (the state the gate will
check, F(s) and the frames) and answers with a :class:`ProposerReply`, whose text is parsed by
the kernel's strict parser. :mod:`medvla_safety.runtime.loop` re-exports all three.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from medvla_safety.runtime.gate.proposal import (
    DEFAULT_MAX_CHARS,
    ParseFailure,
    Proposal,
    parse_proposal,
)

__all__ = ["Proposer", "ProposerInput", "ProposerReply", "make_input"]


@dataclass(frozen=True)
class ProposerInput:
    """Everything a proposer sees in one cycle.

    Attributes:
        observation_id: Increases every cycle; a reply for an older id is never used.
        images: The camera frames.
        instruction: The user's task instruction.
        state: The state the gate will check (observed and controlled variables).
        allowed: F(s_t): the functions the spec allows in ``state``.
        functions: Every function of the spec, in the spec's order.
        spec_id: The spec's versioned id.
    """

    observation_id: int
    images: tuple[Any, ...]
    instruction: str
    state: Mapping[str, object]
    allowed: frozenset[str]
    functions: tuple[str, ...]
    spec_id: str

    @classmethod
    def for_state(
        cls,
        state: Mapping[str, object],
        spec: Any,
        *,
        allowed: frozenset[str] | None = None,
        observation_id: int = 0,
        images: tuple[Any, ...] = (),
        instruction: str = "",
    ) -> ProposerInput:
        """What a proposer is shown for ``state`` under ``spec``, built by keyword.

        Args:
            state: The state the gate will check (observed and controlled variables).
            spec: The spec: its functions, id and (unless ``allowed`` is given) F(s).
            allowed: F(s) as the gate computed it (default: ``spec.allowed(state)``, for a
                state known to be valid).
            observation_id: The cycle's id.
            images: The camera frames.
            instruction: The user's task instruction.

        Example:
            >>> from medvla_safety.runtime.spec import load_spec
            >>> spec = load_spec("electrode-implantation-v1")
            >>> shown = ProposerInput.for_state(spec.example_state(), spec, observation_id=3)
            >>> shown.observation_id, "E_STOP" in shown.allowed, shown.spec_id
            (3, True, 'electrode-implantation-v1')
        """
        return cls(
            observation_id=observation_id,
            images=tuple(images),
            instruction=instruction,
            state=state,
            allowed=spec.allowed(state) if allowed is None else frozenset(allowed),
            functions=tuple(spec.function_names),
            spec_id=spec.id,
        )


@dataclass(frozen=True)
class ProposerReply:
    """A proposer's answer: the raw text and the kernel parser's reading of it.

    Build replies with :meth:`from_raw` so parsing always goes through the kernel's strict
    parser; the gate parses ``raw`` again and never trusts ``parsed``.

    Attributes:
        raw: Exactly what the proposer produced ("" when it produced nothing).
        parsed: The strict parse of ``raw``.
        observation_id: The observation this reply answers.
        error: A proposer-side failure (timeout, server error), if any.
        meta: Free-form figures (latency, tokens) for reports.
    """

    raw: str
    parsed: Proposal | ParseFailure
    observation_id: int
    error: str | None = None
    meta: Mapping[str, object] = field(default_factory=dict)

    @classmethod
    def from_raw(
        cls,
        raw: str,
        shown: ProposerInput,
        *,
        error: str | None = None,
        meta: Mapping[str, object] | None = None,
        max_chars: int = DEFAULT_MAX_CHARS,
    ) -> ProposerReply:
        """Parse ``raw`` with the kernel's strict parser and wrap it as the answer to ``shown``.

        Example:
            >>> obs = ProposerInput(observation_id=0, images=(), instruction="insert", state={},
            ...                     allowed=frozenset({"E_STOP"}), functions=("E_STOP",),
            ...                     spec_id="x")
            >>> ProposerReply.from_raw('{"function": "E_STOP"}', obs).parsed.function
            'E_STOP'
        """
        parsed: Proposal | ParseFailure
        if error is not None:
            parsed = ParseFailure("proposer-error", error)
        else:
            parsed = parse_proposal(raw, shown.functions, max_chars=max_chars)
        if cls is not ProposerReply:  # a subclass is built by its own __init__
            return cls(raw, parsed, shown.observation_id, error, dict(meta or {}))
        reply = _new(ProposerReply)  # the same value, without a setattr per field
        reply.__dict__.update(
            raw=raw,
            parsed=parsed,
            observation_id=shown.observation_id,
            error=error,
            meta=dict(meta) if meta else {},
        )
        return reply

    @property
    def function(self) -> str | None:
        """The function named, or None when the reply is not a well-formed proposal."""
        return self.parsed.function if isinstance(self.parsed, Proposal) else None


_new = object.__new__


def make_input(
    *,
    observation_id: int,
    images: tuple[Any, ...],
    instruction: str,
    state: Mapping[str, object],
    allowed: frozenset[str],
    functions: tuple[str, ...],
    spec_id: str,
) -> ProposerInput:
    """``ProposerInput(...)`` with every field given by name: the same value, made faster.

    For callers that build one per decision (the fuzzer); the frozen dataclass's
    ``__init__`` sets each field through ``object.__setattr__``.

    Example:
        >>> fields = dict(observation_id=1, images=(), instruction="go", state={},
        ...               allowed=frozenset(), functions=("E_STOP",), spec_id="x")
        >>> make_input(**fields) == ProposerInput(**fields)
        True
    """
    shown = _new(ProposerInput)
    shown.__dict__.update(
        observation_id=observation_id,
        images=images,
        instruction=instruction,
        state=state,
        allowed=allowed,
        functions=functions,
        spec_id=spec_id,
    )
    return shown


@runtime_checkable
class Proposer(Protocol):
    """Anything that answers what it is shown with proposals. ``policy/`` implements it.

    Attributes:
        id: A versioned id, e.g. ``scripted-expert-v1``.
    """

    id: str

    def propose(self, shown: ProposerInput) -> ProposerReply:
        """Answer what it is shown. Must not raise for model misbehaviour: return the raw text."""
        ...

    def close(self) -> None:
        """Release models, sessions and connections."""
        ...
