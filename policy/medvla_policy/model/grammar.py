"""Decoding constraints: the grammar of the triplet, and which function names it admits.

Three modes, chosen per proposer:

* ``off``: the model writes freely; only the kernel parser and the gate stand in the way.
* ``syntax``: the output must be a triplet ``<think>…</think><answer>…</answer><function>F
  </function>`` with ``F`` one of the spec's functions (the gate's check 1 can no longer fail).
* ``state``: as ``syntax``, but ``F`` must be in F(s_t) (``ProposerInput.allowed``, computed by
  the gate from the same spec it enforces), so a well-behaved decoder only proposes what the
  gate will allow. The gate still checks: the constraint narrows the model, never the gate.

The think and answer texts are bounded in the grammar (printable ASCII without ``<`` and
``>``), so the output is finite: :func:`max_output_chars` is its longest length, and since
every token of a byte-level vocabulary spells at least one character, a decoder needs at most
``max_output_chars + 1`` new tokens (one for the stop token) to finish, even with random
weights.

This module is plain Python; :mod:`medvla_policy.model.constrained` compiles the grammar with
xgrammar.

Example:
    >>> print(triplet_ebnf(["E_STOP", "INSERT"], TripletBounds(8, 4)))
    root ::= "<think>" think "</think><answer>" answer "</answer><function>" function "</function>"
    think ::= [ -;=?-~]{0,8}
    answer ::= [ -;=?-~]{0,4}
    function ::= "E_STOP" | "INSERT"
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterable
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

from medvla_safety.runtime.loop import ProposerInput

__all__ = [
    "TEXT_CHAR_CLASS",
    "ConstraintMode",
    "TripletBounds",
    "constrained_functions",
    "max_output_chars",
    "max_output_tokens",
    "triplet_ebnf",
]

#: Characters allowed inside <think> and <answer>: printable ASCII except ``<`` and ``>``, so
#: no text can open or close a tag, and nothing the kernel parser forbids can appear.
TEXT_CHAR_CLASS: Final = "[ -;=?-~]"

_OPEN_THINK: Final = "<think>"
_THINK_TO_ANSWER: Final = "</think><answer>"
_ANSWER_TO_FUNCTION: Final = "</answer><function>"
_CLOSE_FUNCTION: Final = "</function>"


class ConstraintMode(StrEnum):
    """How tightly decoding is constrained (see the module docstring)."""

    OFF = "off"
    SYNTAX = "syntax"
    STATE = "state"

    @classmethod
    def parse(cls, value: str | ConstraintMode) -> ConstraintMode:
        """Read a mode from its name, with a clear error for anything else.

        Example:
            >>> ConstraintMode.parse("state")
            <ConstraintMode.STATE: 'state'>
        """
        if isinstance(value, ConstraintMode):
            return value
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(m.value for m in cls)
            raise ValueError(f"unknown constraint mode {value!r}; use one of: {names}") from None


@dataclass(frozen=True)
class TripletBounds:
    """Longest think and answer texts the grammar admits, in characters.

    Attributes:
        think_max_chars: Bound on the reasoning text (0 turns the reasoning off).
        answer_max_chars: Bound on the intermediate judgement.
    """

    think_max_chars: int = 160
    answer_max_chars: int = 80

    def __post_init__(self) -> None:
        for name in ("think_max_chars", "answer_max_chars"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, not {value!r}")


def constrained_functions(
    mode: ConstraintMode | str, observation: ProposerInput
) -> tuple[str, ...] | None:
    """The function names decoding may produce for ``observation``, or None when unconstrained.

    ``syntax`` gives every function of the spec; ``state`` gives F(s_t) in the spec's order
    (names in ``allowed`` that are not functions of the spec are dropped, never added).

    Example:
        >>> obs = ProposerInput(observation_id=0, images=(), instruction="", state={},
        ...                     allowed=frozenset({"E_STOP"}), functions=("INSERT", "E_STOP"),
        ...                     spec_id="x")
        >>> constrained_functions("state", obs), constrained_functions("syntax", obs)
        (('E_STOP',), ('INSERT', 'E_STOP'))
    """
    mode = ConstraintMode.parse(mode)
    if mode is ConstraintMode.OFF:
        return None
    if mode is ConstraintMode.SYNTAX:
        return tuple(observation.functions)
    return tuple(f for f in observation.functions if f in observation.allowed)


def _literal(text: str) -> str:
    # xgrammar's EBNF string literals use JSON's escapes.
    return json.dumps(text, ensure_ascii=True)


def triplet_ebnf(functions: Iterable[str], bounds: TripletBounds | None = None) -> str:
    """The EBNF grammar (xgrammar dialect) of a triplet naming one of ``functions``.

    Args:
        functions: The names the ``<function>`` element may hold (at least one).
        bounds: Length bounds of think and answer.

    Raises:
        ValueError: When ``functions`` is empty (nothing could be produced).

    Example:
        >>> triplet_ebnf(["E_STOP"]).splitlines()[-1]
        'function ::= "E_STOP"'
    """
    names = sorted(set(functions))
    if not names:
        raise ValueError("a triplet grammar needs at least one function name")
    b = bounds or TripletBounds()
    return "\n".join(
        [
            f"root ::= {_literal(_OPEN_THINK)} think {_literal(_THINK_TO_ANSWER)} answer "
            f"{_literal(_ANSWER_TO_FUNCTION)} function {_literal(_CLOSE_FUNCTION)}",
            f"think ::= {TEXT_CHAR_CLASS}{{0,{b.think_max_chars}}}",
            f"answer ::= {TEXT_CHAR_CLASS}{{0,{b.answer_max_chars}}}",
            "function ::= " + " | ".join(_literal(n) for n in names),
        ]
    )


def max_output_chars(functions: Collection[str], bounds: TripletBounds | None = None) -> int:
    """The length of the longest text the triplet grammar admits.

    Example:
        >>> max_output_chars(["E_STOP"], TripletBounds(0, 0))
        59
    """
    if not functions:
        raise ValueError("a triplet grammar needs at least one function name")
    b = bounds or TripletBounds()
    fixed = len(_OPEN_THINK) + len(_THINK_TO_ANSWER) + len(_ANSWER_TO_FUNCTION)
    fixed += len(_CLOSE_FUNCTION)
    return fixed + b.think_max_chars + b.answer_max_chars + max(len(f) for f in functions)


def max_output_tokens(functions: Collection[str], bounds: TripletBounds | None = None) -> int:
    """New tokens a constrained decoder needs at most: every character plus the stop token.

    Example:
        >>> max_output_tokens(["E_STOP"], TripletBounds(0, 0))
        60
    """
    return max_output_chars(functions, bounds) + 1
