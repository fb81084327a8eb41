"""The Perceive–Reason–Gate–Execute–Update loop and the small protocols it drives.

A :class:`Plant` (the MuJoCo simulator in ``sim/`` or a real robot) gives observations and
executes functions; a :class:`Proposer` (``policy/``) answers observations with a proposal;
the :class:`~medvla_safety.gate.Gate` decides; the audit sink records. Nothing here imports
a simulator or a model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from medvla_safety.gate.proposal import DEFAULT_MAX_CHARS, ParseFailure, Proposal, parse_proposal

__all__ = [
    "ExecutionResult",
    "Observation",
    "Plant",
    "Proposer",
    "ProposerInput",
    "ProposerReply",
]


@dataclass(frozen=True)
class Observation:
    """What the plant shows after a step: frames, the measured state and, in simulation, truth.

    Attributes:
        images: The camera frames (in ``sim/``: two ``H×W×3`` uint8 arrays, one per view).
        measured: The observed state variables as perception measured them, keyed by the spec's
            variable names (e.g. ``camera_ok``, ``exposure``, ``err_x_um``).
        timestamp: When the measurement was taken, in the gate's clock (seconds).
        truth: Ground truth, only from simulators (never shown to the gate or the proposer).
    """

    images: tuple[Any, ...]
    measured: Mapping[str, object]
    timestamp: float
    truth: Mapping[str, object] | None = None


@dataclass(frozen=True)
class ExecutionResult:
    """What the plant reports after executing one function.

    Attributes:
        function: The function executed.
        ok: Whether the skill completed its bounded step.
        detail: A short note for people (``"tip passed the hole"``, ``"touched electrode"``).
        truth: Ground truth after the step, only from simulators.
    """

    function: str
    ok: bool
    detail: str = ""
    truth: Mapping[str, object] | None = None


@runtime_checkable
class Plant(Protocol):
    """A robot or simulator the loop can drive. Four methods; ``sim/`` implements it."""

    def reset(self, *, seed: int | None = None) -> Observation:
        """Start an episode and return the first observation."""
        ...

    def execute(self, function: str) -> ExecutionResult:
        """Execute one bounded step of ``function`` (only ever called for allowed functions)."""
        ...

    def observe(self) -> Observation:
        """Render, perceive and return the current observation."""
        ...

    def close(self) -> None:
        """Release renderers and hardware."""
        ...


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
        observation: ProposerInput,
        *,
        error: str | None = None,
        meta: Mapping[str, object] | None = None,
        max_chars: int = DEFAULT_MAX_CHARS,
    ) -> ProposerReply:
        r"""Parse ``raw`` with the kernel's strict parser and wrap it for ``observation``.

        Example:
            >>> obs = ProposerInput(0, (), "insert", {}, frozenset({"E_STOP"}), ("E_STOP",), "x")
            >>> ProposerReply.from_raw("{\\"function\\": \\"E_STOP\\"}", obs).parsed.function
            'E_STOP'
        """
        parsed: Proposal | ParseFailure
        if error is not None:
            parsed = ParseFailure("proposer-error", error)
        else:
            parsed = parse_proposal(raw, observation.functions, max_chars=max_chars)
        return cls(raw, parsed, observation.observation_id, error, dict(meta or {}))

    @property
    def function(self) -> str | None:
        """The function named, or None when the reply is not a well-formed proposal."""
        return self.parsed.function if isinstance(self.parsed, Proposal) else None


@runtime_checkable
class Proposer(Protocol):
    """Anything that answers observations with proposals. ``policy/`` implements it.

    Attributes:
        id: A versioned id, e.g. ``scripted-expert-v1``.
    """

    id: str

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer one observation. Must not raise for model misbehaviour: return the raw text."""
        ...

    def close(self) -> None:
        """Release models, sessions and connections."""
        ...
