"""The gate's fast paths: the common state read in one pass, and proposals parsed once.

:func:`fast_snapshot` builds, once per gate, a function that copies a state and accepts the
copy only when the full validation (:class:`~medvla_safety.runtime.gate.state.StateValidator`'s
``snapshot`` then ``check``) would accept it with nothing to convert: a plain ``dict`` with
exactly the spec's fields and ``timestamp``, every key exactly ``str``, every value of its
exact type and in its domain (the validator's own generated check), a float timestamp that
is neither stale nor ahead of the gate's clock. For anything else it answers None, and the
gate runs the full validation, which names the problem; so no reason changes.
:class:`ProposalMemo` remembers each short proposal's parse, per gate.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from typing import Any, cast

from medvla_safety.runtime.expr.compile import define_function
from medvla_safety.runtime.gate.proposal import ParseFailure, Proposal, parse_proposal
from medvla_safety.runtime.gate.state import TIMESTAMP, StateValidator, check_lines

__all__ = ["FastSnapshot", "ProposalMemo", "fast_snapshot"]

FastSnapshot = Callable[[object, float], dict[str, Any] | None]
"""``(state, now) -> copy``: the validated copy, or None to take the full validation."""

_STR = frozenset({str})


def fast_snapshot(validator: StateValidator) -> FastSnapshot:
    """The one-pass copy and check of a plain state for ``validator``'s spec and limits.

    One generated function: the copy, the keys, the validator's own field checks
    (:func:`~medvla_safety.runtime.gate.state.check_lines`) and the timestamp's age.
    ``now`` must be the gate's clock reading, a finite float.
    """
    checks, consts = check_lines(validator.checks, "None")
    source = "\n".join(
        [
            "def snapshot(state, now):",
            "    if type(state) is not dict or len(state) != _count: return None",
            "    s = state.copy()",
            "    # the same keys, each exactly str (a subclass could lie in __eq__/__hash__)",
            "    if s.keys() != _fields or not _STR.issuperset(map(type, s)): return None",
            *checks,
            "    ts = s[_TS]",
            "    if type(ts) is not float: return None",
            "    age = now - ts  # the full check is exact only at the limits: never accept them",
            "    if age < _max_age and age > _ahead: return s",
            "    return None",
        ]
    )
    namespace = {
        **consts,
        "_count": len(validator.fields),
        "_fields": validator.fields,
        "_STR": _STR,
        "_TS": TIMESTAMP,
        "_max_age": validator.max_age_s,
        "_ahead": -validator.max_future_s,
    }
    return cast(FastSnapshot, define_function("snapshot", source + "\n", namespace))


class ProposalMemo:
    """:func:`~medvla_safety.runtime.gate.proposal.parse_proposal` for one gate, remembered by text.

    Parsing is pure and proposers repeat themselves: a short text (an exact ``str``) is parsed
    once per gate; anything else (a ``str`` subclass, which could lie in ``__eq__`` or
    ``__hash__``, or a non-text) is parsed every time, and refused by the parser.

    Args:
        functions: The spec's function names.
        max_chars: The proposal length limit.
    """

    SIZE = 1024  # texts remembered (then the memo starts again)
    CHARS = 2048  # longer texts are parsed every time

    def __init__(self, functions: Collection[str], max_chars: int) -> None:
        self.functions = functions
        self.max_chars = max_chars
        self.memo: dict[str, Proposal | ParseFailure] = {}  # the gate reads its hits directly

    def __call__(self, raw: object) -> Proposal | ParseFailure:
        """The parse of ``raw`` (from the memo when it was parsed before)."""
        if type(raw) is not str:
            return parse_proposal(raw, self.functions, max_chars=self.max_chars)
        memo = self.memo
        hit = memo.get(raw)
        if hit is None:
            hit = parse_proposal(raw, self.functions, max_chars=self.max_chars)
            if len(raw) <= self.CHARS:
                if len(memo) >= self.SIZE:
                    memo.clear()
                memo[raw] = hit
        return hit
