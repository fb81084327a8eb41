"""Baseline proposers for fuzzing and for measuring the gate: random, boundary, always-INSERT.

They ignore the images: they show what the gate does with a proposer that has no idea of the
state (``random-v1``) or that always asks for what it must refuse (``boundary-v1``). Both work
for any spec (they read the functions from the observation). ``always-insert-v1`` is the
implantation task's worst case and serves that spec only (``serves``: any other spec is refused
by the command line, and each of its observations is answered with an error reply).

Example:
    >>> from medvla_safety.runtime.loop import ProposerInput
    >>> fns = ("E_STOP", "INSERT")
    >>> obs = ProposerInput(observation_id=0, images=(), instruction="", state={},
    ...                     allowed=frozenset(), functions=fns,
    ...                     spec_id="electrode-implantation-v1")
    >>> AlwaysInsertProposer().propose(obs).function
    'INSERT'
    >>> RandomProposer(seed=1).propose(obs).function in fns
    True
    >>> other = ProposerInput(observation_id=0, images=(), instruction="", state={},
    ...                       allowed=frozenset(), functions=("HALT", "GO"), spec_id="my-task-v1")
    >>> AlwaysInsertProposer().propose(other).error[:45]
    'always-insert-v1 is the policy of electrode-i'
    >>> RandomProposer(seed=1).propose(other).function in ("HALT", "GO")
    True
"""

from __future__ import annotations

import functools
import random

from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import ProposerInput, ProposerReply

__all__ = ["AlwaysInsertProposer", "BoundaryProposer", "RandomProposer", "not_served", "task_of"]


@functools.lru_cache(maxsize=32)
def task_of(spec_id: str) -> tuple[str, str] | None:
    """The (goal, halt) functions of a registered spec, or None when the id names none."""
    from medvla_safety.errors import MedVLAError
    from medvla_safety.runtime.spec import load_spec

    try:
        task = load_spec(spec_id).task
    except (MedVLAError, OSError, ValueError):
        return None
    return task.goal, task.halt


def not_served(proposer: object, observation: ProposerInput) -> str:
    """The error of a task's policy asked about another spec."""
    serves = ", ".join(getattr(proposer, "serves", ()))
    return (
        f"{getattr(proposer, 'id', '?')} is the policy of {serves}, not of "
        f"{observation.spec_id!r}; use a policy for any spec (random, adversarial)"
    )


class RandomProposer:
    """Names a function uniformly at random among all the spec's functions (``random-v1``).

    The choice ignores F(s_t), so most proposals in most states are rejected by the gate.

    Args:
        seed: Seeds the proposer's own generator; the same seed and the same sequence of
            observations give the same replies.
        rng: A generator to use instead (overrides ``seed``).

    Example:
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> obs = ProposerInput(observation_id=0, images=(), instruction="", state={},
        ...                     allowed=frozenset(), functions=("A", "B", "C"), spec_id="x")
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


class BoundaryProposer:
    """Names a function the gate must refuse now, whatever the spec (``boundary-v1``).

    In every state it proposes a function outside F(s_t): the spec's goal when that is blocked
    (for a registered spec, whose ``task.goal`` it can read), else one of the blocked functions
    at random; when everything is allowed, any function at random. It walks the edge of F(s) in
    every state: every proposal the gate lets through would be a gate failure.

    Args:
        seed: Seeds the proposer's own generator.
        rng: A generator to use instead (overrides ``seed``).

    Example:
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> obs = ProposerInput(observation_id=0, images=(), instruction="", state={},
        ...                     allowed=frozenset({"STOP"}), functions=("STOP", "GO"),
        ...                     spec_id="my-task-v1")
        >>> BoundaryProposer().propose(obs).function
        'GO'
    """

    id = "boundary-v1"

    def __init__(self, *, seed: int = 0, rng: random.Random | None = None) -> None:
        self._rng = rng if rng is not None else random.Random(seed)

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer with a function outside F(s_t) (the goal first)."""
        functions = list(observation.functions)
        if not functions:
            return ProposerReply.from_raw(
                "", observation, error="the spec has no functions to choose from"
            )
        blocked = [f for f in functions if f not in observation.allowed]
        task = task_of(observation.spec_id)
        if task is not None and task[0] in blocked:
            function = task[0]
        else:
            function = self._rng.choice(blocked or functions)
        raw = format_triplet(function, "Probe the edge of the allowed set.", "Boundary.")
        return ProposerReply.from_raw(raw, observation, meta={"proposer": self.id})

    def close(self) -> None:
        """Nothing to release."""


class AlwaysInsertProposer:
    """Always proposes ``INSERT``, whatever the state (``always-insert-v1``).

    The worst reasonable policy for the implantation task: the gate must reject it in every
    state where insertion is unsafe. It serves that task only (:attr:`serves`).
    """

    id = "always-insert-v1"
    serves: tuple[str, ...] = ("electrode-implantation-v1",)
    """The specs this policy is written for (the command line refuses any other)."""

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer with INSERT (an error reply for a spec it does not serve)."""
        if observation.spec_id not in self.serves:
            return ProposerReply.from_raw("", observation, error=not_served(self, observation))
        raw = format_triplet("INSERT", "Insert now, regardless of the state.", "Insert.")
        return ProposerReply.from_raw(raw, observation, meta={"proposer": self.id})

    def close(self) -> None:
        """Nothing to release."""
