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
from typing import Any, Final, cast

from medvla_safety.runtime.expr.compile import _Codegen, define_function
from medvla_safety.runtime.gate.monitor import Monitor, same_terms
from medvla_safety.runtime.gate.proposal import ParseFailure, Proposal, parse_proposal
from medvla_safety.runtime.gate.state import TIMESTAMP, StateValidator, check_lines
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["START", "WHAT_IF", "FastSnapshot", "FastSteps", "ProposalMemo", "Step", "fast_snapshot"]

FastSnapshot = Callable[[object, float], dict[str, Any] | None]
"""``(state, now) -> copy``: the validated copy, or None to take the full validation."""

_STR = frozenset({str})


def _copy_lines(validator: StateValidator) -> tuple[list[str], dict[str, object]]:
    """The statements that copy a plain state into ``s`` and check it (None when they fail)."""
    checks, consts = check_lines(validator.checks, "None")
    lines = [
        "    if type(state) is not dict or len(state) != _count: return None",
        "    s = state.copy()",
        "    # the same keys, each exactly str (a subclass could lie in __eq__/__hash__)",
        "    if s.keys() != _fields or not _STR.issuperset(map(type, s)): return None",
        *checks,
        "    ts = s[_TS]",
        "    if type(ts) is not float: return None",
        "    age = now - ts  # the full check is exact only at the limits: never accept them",
        "    if not (age < _max_age and age > _ahead): return None",
    ]
    namespace = {
        **consts,
        "_count": len(validator.fields),
        "_fields": validator.fields,
        "_STR": _STR,
        "_TS": TIMESTAMP,
        "_max_age": validator.max_age_s,
        "_ahead": -validator.max_future_s,
    }
    return lines, namespace


def fast_snapshot(validator: StateValidator) -> FastSnapshot:
    """The one-pass copy and check of a plain state for ``validator``'s spec and limits.

    One generated function: the copy, the keys, the validator's own field checks
    (:func:`~medvla_safety.runtime.gate.state.check_lines`) and the timestamp's age.
    ``now`` must be the gate's clock reading, a finite float.
    """
    lines, namespace = _copy_lines(validator)
    source = "\n".join(["def snapshot(state, now):", *lines, "    return s"]) + "\n"
    return cast(FastSnapshot, define_function("snapshot", source, namespace))


Step = Callable[[object, float, dict[str, Any], dict[str, Any] | None], Any]
"""``(state, now, values, mid) -> s | (s,) | None``: see :class:`FastSteps`."""

WHAT_IF: Final = "what-if"
"""The key of a decision with no run (:meth:`Gate.evaluate`): controlled values as given."""
START: Final = "start"
"""The key of a run's decision with no previous step to judge (``mid`` is None)."""


class FastSteps:
    """The gate's common decision for one function: one generated call, built on first use.

    A step is :func:`fast_snapshot`'s copy and checks, then, in a run, the controlled values
    equal to the gate's and every transition rule judged after the last step holding (what
    :meth:`~medvla_safety.runtime.gate.monitor.Monitor.agreed` answers), then the function's
    guard, each in the code its own generator writes, in one body. It answers the copy ``s``
    when the guard holds, ``(s,)`` when only the guard fails (the gate explains it), and None
    when anything else fails or is out of the common case: the gate then decides the slow
    way, which names the problem, so no decision changes. Keyed by the run position
    (:data:`WHAT_IF`, :data:`START`, or the variables the last step left unknown in ``mid``).
    The caller keeps to the common case: a run not lost, nothing pending, no state rules.
    """

    def __init__(self, spec: Spec, validator: StateValidator, monitor: Monitor) -> None:
        self._copy, self._namespace = _copy_lines(validator)
        self._guards = {name: f.guard for name, f in spec.functions.items()}
        self._monitor = monitor
        self.by_key: dict[object, dict[str, Step]] = {}  # the gate reads these directly

    def build(self, function: str, key: object, controlled: tuple[str, ...]) -> Step:
        """The step of ``function`` at run position ``key`` (built once, then remembered).

        ``controlled`` names the run's controlled variables (``Controlled.names``), the ones
        the full path compares.
        """
        cg = _Codegen(prefix="_g")  # the guard's constants, apart from the monitor's
        guard = cg.pred(self._guards[function])
        run: list[str] = []
        if key != WHAT_IF:
            terms = same_terms(controlled)
            if key != START:
                assert isinstance(key, frozenset)
                terms += [f"({r.code})" for r in self._monitor.judged(key)[0]]
            if terms:  # v and m after the copy's checks, which use a local v
                run += [
                    "    v, m = values, mid",
                    f"    if not ({' and '.join(terms)}): return None",
                ]
        lines = ["def step(state, now, values, mid):", *self._copy, *run]
        lines += [f"    if {guard}: return s", "    return (s,)"]
        namespace = {**self._monitor.consts, **cg.consts, **self._namespace}
        source = "\n".join(lines) + "\n"
        step = cast(Step, define_function("step", source, namespace, label=f"step-{function}"))
        self.by_key.setdefault(key, {})[function] = step
        return step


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
