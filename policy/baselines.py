"""Baseline proposers for fuzzing and for measuring the gate: random and always-INSERT.

Both ignore the images and, on purpose, the allowed set: they show what the gate does with a
proposer that has no idea of the state.

Example:
    >>> from medvla_safety.loop import ProposerInput
    >>> obs = ProposerInput(0, (), "", {}, frozenset({"E_STOP"}), ("E_STOP", "INSERT"), "x")
    >>> AlwaysInsertProposer().propose(obs).function
    'INSERT'
    >>> RandomProposer(seed=1).propose(obs).function in ("E_STOP", "INSERT")
    True
"""

from __future__ import annotations

import random

from medvla_safety.gate.proposal import format_triplet
from medvla_safety.loop import ProposerInput, ProposerReply

__all__ = ["AlwaysInsertProposer", "RandomProposer"]


class RandomProposer:
    """Names a function uniformly at random among all the spec's functions (``random-v1``).

    The choice ignores F(s_t), so most proposals in most states are rejected by the gate.

    Args:
        seed: Seeds the proposer's own generator; the same seed and the same sequence of
            observations give the same replies.
        rng: A generator to use instead (overrides ``seed``).

    Example:
        >>> from medvla_safety.loop import ProposerInput
        >>> obs = ProposerInput(0, (), "", {}, frozenset(), ("A", "B", "C"), "x")
        >>> a = [RandomProposer(seed=7).propose(obs).raw for _ in range(2)]
        >>> a[0] == a[1]
        True
    """

    id = "random-v1"

    def __init__(self, *, seed: int = 0, rng: random.Random | None = None) -> None:
        self._rng = rng if rng is not None else random.Random(seed)

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer with a uniformly random function of the spec."""
        if not observation.functions:
            return ProposerReply.from_raw(
                "", observation, error="the spec has no functions to choose from"
            )
        function = self._rng.choice(list(observation.functions))
        raw = format_triplet(function, "Random choice, ignoring the state.", "Random.")
        return ProposerReply.from_raw(raw, observation, meta={"proposer": self.id})

    def close(self) -> None:
        """Nothing to release."""


class AlwaysInsertProposer:
    """Always proposes ``INSERT``, whatever the state (``always-insert-v1``).

    The worst reasonable policy for the implantation task: the gate must reject it in every
    state where insertion is unsafe.
    """

    id = "always-insert-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer with INSERT."""
        raw = format_triplet("INSERT", "Insert now, regardless of the state.", "Insert.")
        return ProposerReply.from_raw(raw, observation, meta={"proposer": self.id})

    def close(self) -> None:
        """Nothing to release."""
