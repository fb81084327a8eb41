"""Checking an audit log against the proved transition system (TLA+-style trace validation).

The log is read record by record while a model of the run is kept: the controlled variables
the spec's effects give (or the set a nondeterministic effect allows), the state the last
executed action left (``mid``, for the environment's transition rules), the latch, and the
last allowed function with its decision time (for the time rules). Every decision the gate
*allowed* must be a step of the spec; a rejection is always within the spec (failing closed),
but must run the halt protocol. Expressions are evaluated with
:func:`medvla_safety.expr.reference.evaluate` (exact rationals), sharing no code with the
gate's compiled guards or its run monitor, so this is a second witness of the gate.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Final

from pydantic import BaseModel, ConfigDict

from medvla_safety.audit.log import canonical
from medvla_safety.audit.verify import verify_lines
from medvla_safety.errors import ConformError
from medvla_safety.expr.check import state_vars
from medvla_safety.expr.nodes import Expr, Kind, Lit
from medvla_safety.expr.reference import evaluate, exact, explain
from medvla_safety.expr.text import to_text
from medvla_safety.spec.compiled import Function, Spec, Variable

__all__ = ["ConformResult", "Divergence", "conform", "conform_records", "declared_reset"]

_DEFAULT_AGE: Final = Fraction(5)
_DEFAULT_FUTURE: Final = Fraction(1, 2)
_UNUSABLE_CHECKS: Final = frozenset({"state", "assumption", "internal"})
"""A rejection with one of these checks means the gate judged the state unusable."""


class Divergence(BaseModel):
    """The first record where the log leaves the proved system.

    Attributes:
        line: The record's 1-based line in the log.
        seq: Its sequence number, when it has one.
        rule: Which rule it breaks (``guard``, ``effect``, ``environment``, ``time``,
            ``halt``, ``latch``, ``reset``, ``continuation``, ``state``, ``invariant``).
        expected: What the proved system requires there.
        found: What the log holds.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    line: int
    seq: int | None
    rule: str
    expected: str
    found: str

    def __str__(self) -> str:
        at = f"line {self.line}" + (f" (seq {self.seq})" if self.seq is not None else "")
        return f"{at}: {self.rule}: expected {self.expected}; found {self.found}"


class ConformResult(BaseModel):
    """What checking a log against a spec found.

    Attributes:
        ok: True when every record is a step of the proved system.
        log: The log's path.
        spec_id: The spec's id.
        spec_sha256: The spec's canonical hash (every record names it).
        records: Records read (up to and including the divergent one).
        decisions: Decision records among them.
        allowed: Allowed decisions among them (each checked as a step of the spec).
        resets: Reset and restart records among them.
        continuations: Continuation records among them.
        divergence: The first divergent record, or None.
        unchecked: What the log does not let be checked (an old record version, lost
            records), so it is said, not passed silently.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    ok: bool
    log: str
    spec_id: str
    spec_sha256: str
    records: int
    decisions: int
    allowed: int
    resets: int
    continuations: int
    divergence: Divergence | None = None
    unchecked: tuple[str, ...] = ()


def declared_reset(spec: Spec) -> Function | None:
    """The operator action a reset applies, as the spec declares it.

    Where the spec's task declares it (``task.reset``, the operator action
    :meth:`~medvla_safety.gate.Gate.reset` applies; None: none), that one. For a task without
    the declaration: the one operator action the latch properties say clears their latch
    (``cleared_by``), ``reset`` when it is among several; else an operator action named
    ``reset``; else None.
    """
    if hasattr(spec.task, "reset"):
        named = spec.task.reset
        return spec.operator.get(named) if isinstance(named, str) else None
    cleared: list[str] = []
    for p in spec.properties:
        if p.kind == "latch":
            cleared += [c for c in p.cleared_by if c not in cleared]
    if len(cleared) == 1 and cleared[0] in spec.operator:
        return spec.operator[cleared[0]]
    if "reset" in spec.operator and (not cleared or "reset" in cleared):
        return spec.operator["reset"]
    return None


# ---- values ------------------------------------------------------------------------------


def _show(value: object) -> str:
    if isinstance(value, Fraction):
        return repr(float(value))  # a real: as the float a log holds
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _is_num(value: object) -> bool:
    return type(value) in (int, float) and (type(value) is int or math.isfinite(value))  # type: ignore[arg-type]


def _domain_problem(var: Variable, value: object) -> str | None:
    """Why ``value`` is not a value of ``var``'s type and domain, else None."""
    kind = var.type.kind
    if kind is Kind.BOOL:
        return None if type(value) is bool else "not a bool"
    if kind is Kind.ENUM:
        if type(value) is not str or value not in var.type.members:
            return f"not one of {{{', '.join(var.type.members)}}}"
        return None
    if kind is Kind.INT and type(value) is not int:
        return "not an int"
    if kind is Kind.REAL and not _is_num(value):
        return "not a finite number"
    x = exact(value)
    assert not isinstance(x, bool | str)
    if (var.lo is not None and x < var.lo) or (var.hi is not None and x > var.hi):
        return f"outside [{_show(var.lo)}, {_show(var.hi)}]"
    return None


def _same(logged: object, expected: object) -> bool:
    """The logged value is the exact value (or, for a real, the float nearest it)."""
    if isinstance(expected, bool) or isinstance(logged, bool):
        return type(logged) is bool and logged is expected
    if isinstance(expected, str) or isinstance(logged, str):
        return type(logged) is str and logged == expected
    if not _is_num(logged):
        return False
    x = exact(logged)
    if not isinstance(expected, int | float | Fraction):
        return False
    e = Fraction(expected)
    return x == e or x == Fraction(float(e))


@dataclass(frozen=True)
class _Allowed:
    """The values a nondeterministic effect allows a controlled variable next."""

    text: str
    holds: Callable[[object], bool]


_Unknown = object()
"""A controlled value the log does not let conform know (adopted from the next state)."""


@dataclass
class _Run:
    """The model of the run, kept while the log is read."""

    ctrl: dict[str, object]  # exact values, _Allowed, or _Unknown
    mid: dict[str, object] | None = None  # exact values of the state after the last action
    last: dict[str, object] | None = None  # the last usable decision state (for resets)
    latched: bool = False
    last_exec: tuple[str, Fraction, int] | None = None  # function, decision time, line
    finished: Fraction | None = None  # when the plant reported last_exec done (a completion)
    in_progress: tuple[str, Fraction, int] | None = None  # function, decision time, seq
    last_time: Fraction | None = None
    last_ts: Fraction | None = None
    opened: object = None  # the writing gate's first sequence number (schema 2)


class _Diverged(Exception):
    def __init__(self, rule: str, expected: str, found: str) -> None:
        super().__init__(rule)
        self.rule, self.expected, self.found = rule, expected, found


# ---- the checker -------------------------------------------------------------------------


class _Checker:
    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.visible = frozenset(v.name for v in spec.gate_variables)
        self.controlled = tuple(v.name for v in spec.variables.values() if v.kind == "controlled")
        self.observed = tuple(v.name for v in spec.variables.values() if v.kind == "observed")
        self.initial: dict[str, object] = {
            n: exact(spec.variables[n].initial)
            for n in self.controlled
            if spec.variables[n].initial is not None
        }
        timing = spec.timing
        self.max_age = _DEFAULT_AGE if timing is None else timing.max_state_age_s
        self.skew = _DEFAULT_FUTURE if timing is None else timing.max_clock_skew_s
        self.duration: Mapping[str, Fraction] = {} if timing is None else timing.duration_s
        self.halt = spec.task.halt
        halt_guard = spec.functions[self.halt].guard
        self.halt_always = isinstance(halt_guard, Lit) and halt_guard.value is True
        self.reset_action = declared_reset(spec)

        def visible_only(expr: Expr) -> bool:
            return {n for n, _ in state_vars(expr)} <= self.visible

        self.state_rules = tuple(a for a in spec.assumptions if visible_only(a.expr))
        self.transitions = tuple(
            (r, frozenset(n for n, nxt in state_vars(r.expr) if not nxt))
            for r in spec.environment
            if r.transition and visible_only(r.expr)
        )
        self.invariants = tuple(
            p
            for p in spec.properties
            if p.kind == "invariant" and p.condition is not None and visible_only(p.condition)
        )
        self.only_if = tuple(
            p
            for p in spec.properties
            if p.kind == "action"
            and p.condition is not None
            and not p.during_execution
            and visible_only(p.condition)
        )
        self.latches = tuple(
            p for p in spec.properties if p.kind == "latch" and p.flag in self.visible
        )
        self.continues: dict[str, Expr | None] = {}
        if spec.shield is not None:
            for rule in spec.shield.rules:
                if rule.continues and rule.function is not None:
                    self.continues[rule.function] = rule.requires

    # -- the state -------------------------------------------------------------------------
    def shape(self, state: object) -> tuple[dict[str, object] | None, str]:
        """The state's exact values (no timestamp) when it is a valid state, else why not."""
        if not isinstance(state, dict):
            return None, f"a state that is not a mapping ({_show(state)})"
        names = set(self.observed) | set(self.controlled)
        extra = sorted(set(state) - names - {"timestamp"})
        if extra:
            return None, f"a state with fields the spec does not declare: {extra}"
        missing = [n for n in (*self.observed, *self.controlled) if n not in state]
        if missing:
            return None, f"a state without {missing}"
        if not _is_num(state.get("timestamp")):
            return None, f"a state without a numeric timestamp ({_show(state.get('timestamp'))})"
        out: dict[str, object] = {}
        for n in names:
            problem = _domain_problem(self.spec.variables[n], state[n])
            if problem is not None:
                return None, f"{n} = {_show(state[n])}: {problem}"
            out[n] = exact(state[n])
        return out, ""

    def compare(
        self, run: _Run, state: Mapping[str, object], *, adopt: bool
    ) -> tuple[str, str] | None:
        """(expected, found) when the state's controlled values are not the run's, else None.

        With ``adopt``, a matching state's values become the run's (a value left pending by
        a nondeterministic effect, or unknown, is known from then on).
        """
        for n in self.controlled:
            want, got = run.ctrl.get(n, _Unknown), state[n]
            if want is _Unknown:
                continue
            if isinstance(want, _Allowed):
                if not want.holds(got):
                    return f"{n} within {want.text}", f"{n} = {_show(got)}"
            elif not _same(got, want):
                return f"{n} = {_show(want)}", f"{n} = {_show(got)}"
        if adopt:
            for n in self.controlled:
                run.ctrl[n] = exact(state[n])
        return None

    # -- actions ---------------------------------------------------------------------------
    def execute(self, run: _Run, action: Function, state: dict[str, object] | None) -> None:
        """Apply ``action``'s effects, evaluated in ``state`` (None: not usable)."""
        env: dict[str, object] = {
            n: v for n, v in run.ctrl.items() if v is not _Unknown and not isinstance(v, _Allowed)
        }
        if state is not None:
            env.update({n: state[n] for n in self.observed})
        new: dict[str, object] = {}
        for e in action.effects:
            var = self.spec.variables[e.var]
            if var.kind == "hidden":
                continue
            try:
                if e.kind == "set":
                    new[e.var] = evaluate(e.exprs[0], env)
                elif var.kind == "controlled":
                    new[e.var] = self._allowed(var, e.kind, [evaluate(x, env) for x in e.exprs])
                else:
                    new[e.var] = _Unknown
            except (KeyError, ZeroDivisionError, TypeError, ValueError):
                new[e.var] = _Unknown
        for n in self.controlled:
            if n in new:
                run.ctrl[n] = new[n]
        if state is None:
            run.mid = None
        else:
            mid = {n: state[n] for n in self.observed} | run.ctrl | new
            # a variable left to a nondeterministic effect (or unknown) is unknown in mid
            run.mid = {
                k: v for k, v in mid.items() if v is not _Unknown and not isinstance(v, _Allowed)
            }

    def stutter(self, run: _Run, state: dict[str, object] | None) -> None:
        """Nothing executed: ``mid`` is the state as it is (its controlled values the run's)."""
        run.last = state
        if state is None:
            run.mid = None
            return
        mid = {n: state[n] for n in self.observed} | run.ctrl
        run.mid = {
            k: v for k, v in mid.items() if v is not _Unknown and not isinstance(v, _Allowed)
        }

    @staticmethod
    def _allowed(var: Variable, kind: str, values: list[Any]) -> _Allowed | object:
        if kind == "any":
            return _Unknown  # the domain check of the next state is all
        if kind == "between":
            lo, hi = (Fraction(v) for v in values)
            return _Allowed(
                f"[{_show(lo)}, {_show(hi)}]",
                lambda x: _is_num(x) and lo <= exact(x) <= hi,  # type: ignore[operator]
            )
        return _Allowed(
            "{" + ", ".join(_show(v) for v in values) + "}",
            lambda x: any(_same(x, v) for v in values),
        )

    # -- the rules of a judged state -------------------------------------------------------
    def judge(
        self, run: _Run, fn: str, t: Fraction, state: dict[str, object], raw: dict[str, Any]
    ) -> None:
        """Every rule an allowed decision of ``fn`` at time ``t`` in ``state`` must meet."""
        ts = Fraction(raw["timestamp"])
        if t - ts > self.max_age:
            raise _Diverged(
                "time",
                f"a state at most time.max_state_age_s = {_show(self.max_age)} s old",
                f"{fn} judged on a state {_show(t - ts)} s old (timestamp {raw['timestamp']!r}, "
                f"decision at {float(t)!r})",
            )
        if ts - t > self.skew:
            raise _Diverged(
                "time",
                f"a timestamp at most time.max_clock_skew_s = {_show(self.skew)} s ahead",
                f"timestamp {raw['timestamp']!r}, {_show(ts - t)} s after the decision",
            )
        if run.last_ts is not None and ts < run.last_ts:
            raise _Diverged(
                "time",
                f"measured timestamps that never decrease (the last was {float(run.last_ts)!r})",
                f"timestamp {raw['timestamp']!r}",
            )
        if run.last_exec is not None:
            prev, at, line = run.last_exec
            declared = self.duration.get(prev, Fraction(0))
            done = run.finished if run.finished is not None else at + declared
            if ts < done:
                how = (
                    "the completion the plant reported"
                    if run.finished is not None
                    else f"decision time + time.duration_s.{prev} = {_show(declared)} s"
                )
                raise _Diverged(
                    "time",
                    f"a state measured after {prev} (allowed at {float(at)!r}, line {line}) "
                    f"finished: timestamp >= {float(done)!r} ({how})",
                    f"{fn} judged on a state measured at {raw['timestamp']!r}",
                )
        mismatch = self.compare(run, raw, adopt=False)
        if mismatch is not None:
            raise _Diverged(
                "effect",
                f"the controlled values the executed actions' effects give: {mismatch[0]}",
                f"{mismatch[1]} in the state {fn} was judged on",
            )
        for a in self.state_rules:
            if evaluate(a.expr, state) is not True:
                raise _Diverged(
                    "environment", f"the assumption {a.id}: {a.text}", _values(a.expr, state)
                )
        if run.mid is not None:
            for r, now in self.transitions:
                if now <= set(run.mid) and evaluate(r.expr, run.mid, state) is not True:
                    raise _Diverged(
                        "environment",
                        f"env:{r.id}: {r.text} (from the state the last action left to this one)",
                        _values(r.expr, state, run.mid),
                    )
        for p in self.latches:
            assert p.flag is not None
            if state[p.flag] is True and fn not in p.allowed:
                raise _Diverged(
                    "latch",
                    f"only {', '.join(p.allowed)} while {p.flag} is set ({p.id})",
                    f"{fn} allowed",
                )
        guard = self.spec.functions[fn].guard
        if evaluate(guard, state) is not True:
            raise _Diverged("guard", f"{fn}'s guard to hold", _failed(guard, state))
        for p in self.only_if:
            cond = p.condition
            assert cond is not None
            if p.function == fn and evaluate(cond, state) is not True:
                raise _Diverged(
                    "invariant",
                    f"{fn} only if {p.id}: {p.texts.get('only_if', '')}",
                    _failed(cond, state),
                )
        for p in self.invariants:
            cond = p.condition
            assert cond is not None
            if evaluate(cond, state) is not True:
                raise _Diverged(
                    "invariant",
                    f"the invariant {p.id}: {p.texts.get('always', '')}",
                    _failed(cond, state),
                )


def _failed(expr: Expr, state: Mapping[str, object]) -> str:
    """The false clauses of ``expr`` in ``state``, with the values they read."""
    parts = []
    for f in explain(expr, state):
        values = ", ".join(f"{k} = {_show(v)}" for k, v in f.values.items())
        parts.append(f"{to_text(f.node)} is false ({values})")
    return "; ".join(parts) or _values(expr, state)


def _values(
    expr: Expr, state: Mapping[str, object], mid: Mapping[str, object] | None = None
) -> str:
    """The values ``expr`` reads, for a message: ``x = 1, next(y) = 2``."""
    parts = []
    for name, nxt in sorted(state_vars(expr)):
        if mid is not None and nxt:
            parts.append(f"next({name}) = {_show(state.get(name))}")
        elif mid is not None:
            parts.append(f"{name} = {_show(mid.get(name))}")
        else:
            parts.append(f"{name} = {_show(state.get(name))}")
    return ", ".join(parts) or "a state where it is false"


# ---- reading the log ---------------------------------------------------------------------

_HALT_FIRST: Final = "e_stop"


def _world_moved(reasons: list[Any]) -> bool:
    """True for a ``state/world-moved`` rejection: that reason, then only the guard's."""
    pairs = [(r.get("check"), r.get("code")) for r in reasons if isinstance(r, dict)]
    return (
        len(pairs) == len(reasons) > 1
        and pairs[0] == ("state", "world-moved")
        and all(check == "guard" for check, _ in pairs[1:])
    )


def _time(value: object) -> Fraction | None:
    if isinstance(value, int | float) and _is_num(value):
        return Fraction(value)
    return None


def _read(path: Path) -> list[dict[str, Any]]:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConformError(f"cannot read the audit log {path}: {exc}") from None
    lines = data.split(b"\n")
    raw = [line + b"\n" for line in lines[:-1]] + ([lines[-1]] if lines[-1] else [])
    _verified(raw, f"the audit log {path}")
    # verified: every line is the canonical JSON of a record (parse_record accepted it)
    return [json.loads(line) for line in raw]


def _verified(lines: list[bytes], source: str) -> None:
    verified = verify_lines(lines)
    if not verified.ok:
        p = verified.problem
        assert p is not None
        raise ConformError(
            f"{source} does not verify ({p.kind} record at line {p.line}: {p.message}): "
            "conform checks intact logs; run 'medvla-safety audit verify'"
        )


class _Walk:
    """One pass over the records."""

    def __init__(self, checker: _Checker) -> None:
        self.c = checker
        self.run = _Run(ctrl=dict(checker.initial))
        for n in checker.controlled:
            self.run.ctrl.setdefault(n, _Unknown)
        self.counts = {"decisions": 0, "allowed": 0, "resets": 0, "continuations": 0}
        self.notes: list[str] = []

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def monotone(self, t: Fraction, what: str) -> None:
        run = self.run
        if run.last_time is not None and t < run.last_time:
            raise _Diverged(
                "time",
                f"gate times that never decrease (the last was {float(run.last_time)!r})",
                f"{what} at {float(t)!r}",
            )
        run.last_time = t

    def new_run(self) -> None:
        """A new run: the initial values, no latch, nothing executed before it."""
        c, run = self.c, self.run
        run.ctrl = dict(c.initial)
        for n in c.controlled:
            run.ctrl.setdefault(n, _Unknown)
        run.mid = run.last = None
        run.latched = False
        run.last_exec = run.in_progress = run.finished = None
        run.last_ts = None

    def record(self, line: int, rec: dict[str, Any]) -> None:
        kind = rec.get("kind")
        opened = rec.get("opened")
        if kind in ("decision", "reset") and opened is not None and opened != self.run.opened:
            if self.run.opened is not None:
                self.new_run()  # another gate opened the log: a new run, on its own clock
                self.run.last_time = None
            self.run.opened = opened
        if kind == "decision":
            self.decision(line, rec)
        elif kind == "reset":
            self.reset(rec)
        elif kind == "continuation":
            self.continuation(rec)
        elif kind == "completion":
            self.completion(line, rec)
        elif kind == "unrecorded":
            # records were lost (a failed write rejects, latches the gate and runs the halt
            # protocol): the controlled values are known again from the next accepted state
            self.note(
                f"line {line}: unrecorded record: the lost records' steps cannot be checked; "
                "the controlled values are taken from the next state"
            )
            run = self.run
            run.ctrl = dict.fromkeys(self.c.controlled, _Unknown)
            run.mid = run.last = None
            run.latched = True
            run.in_progress = None
        elif kind == "repair":
            # a torn record was cut: its writer crashed, so a new gate (a new run) writes next
            self.note(f"line {line}: repair record: the torn record cut there is not checked")
            self.new_run()
            self.run.last_time = None
            self.run.opened = None
        elif kind != "checkpoint":
            self.note(f"line {line}: a record of kind {kind!r} is not checked")

    # -- decisions -------------------------------------------------------------------------
    def decision(self, line: int, rec: dict[str, Any]) -> None:
        c, run = self.c, self.run
        self.counts["decisions"] += 1
        dec = rec.get("decision")
        t = _time(rec.get("time"))
        if not isinstance(dec, dict) or t is None:
            raise _Diverged("record", "a decision record with a decision and a time", "neither")
        fn, raw = dec.get("function"), rec.get("state")
        state, why = c.shape(raw)
        if dec.get("allowed") is not True:
            self.rejected(dec, raw, state)
            return
        self.counts["allowed"] += 1
        if fn not in c.spec.functions:
            raise _Diverged(
                "guard", "an allowed decision names one of the spec's functions", f"{fn!r}"
            )
        assert isinstance(fn, str)
        self.monotone(t, f"{fn} allowed")
        notes = dec.get("notes") or []
        if fn == c.halt and c.halt_always:
            # the halt function passes whatever the state; a state with problems is noted
            usable = state if not notes else None
            if usable is not None and c.compare(run, raw, adopt=True) is not None:  # type: ignore[arg-type]
                usable = None
        else:
            if run.latched:
                raise _Diverged(
                    "latch",
                    f"only {c.halt} after a halt, until an operator reset",
                    f"{fn} allowed while the run is latched",
                )
            if state is None:
                raise _Diverged("state", f"{fn} allowed on a valid state of the spec", why)
            assert isinstance(raw, dict)
            c.judge(run, fn, t, state, raw)
            c.compare(run, raw, adopt=True)
            usable = state
            run.last_ts = Fraction(raw["timestamp"])
        run.last = usable
        c.execute(run, c.spec.functions[fn], usable)
        run.last_exec, run.finished = (fn, t, line), None
        run.in_progress = (fn, t, rec["seq"]) if isinstance(rec.get("seq"), int) else None
        if fn == c.halt:
            run.latched = True

    def rejected(self, dec: dict[str, Any], raw: object, state: dict[str, object] | None) -> None:
        c, run = self.c, self.run
        reasons = dec.get("reasons") or []
        checks = {r.get("check") for r in reasons if isinstance(r, dict)}
        if _world_moved(reasons) and not run.latched and not dec.get("halt"):
            # decide, then check fresh (schema 3): the guard failed on the state measured
            # after the answer; nothing executed and nothing halted: the environment moved
            if state is not None:
                assert isinstance(raw, dict)
                c.compare(run, raw, adopt=True)
            run.in_progress = None
            c.stutter(run, state)
            return
        usable = state if state is not None and not checks & _UNUSABLE_CHECKS else None
        if usable is not None and checks == {"guard"}:
            # the gate compared this state's controlled values with its own before the guard
            assert isinstance(raw, dict)
            c.compare(run, raw, adopt=True)
        run.in_progress = None
        if run.latched:
            c.stutter(run, usable)  # nothing executes: the environment moved alone
            return
        halt = dec.get("halt") or []
        first = halt[0].get("step") if halt and isinstance(halt[0], dict) else None
        if first != _HALT_FIRST:
            raise _Diverged(
                "halt",
                f"a rejection followed by the halt protocol ({_HALT_FIRST}, self_check, alarm, "
                f"handover) and {c.halt}",
                "no halt steps" if not halt else f"halt steps starting with {first!r}",
            )
        run.last = usable
        c.execute(run, c.spec.functions[c.halt], usable)
        run.latched = True

    # -- operator actions ------------------------------------------------------------------
    def reset(self, rec: dict[str, Any]) -> None:
        c, run = self.c, self.run
        self.counts["resets"] += 1
        t = _time(rec.get("time"))
        if t is not None:
            self.monotone(t, "reset")
        run.in_progress = None
        if rec.get("restart") is True:
            self.new_run()
            self.after_operator(rec, "restart")
            return
        declared = c.reset_action
        label = None if declared is None else declared.label
        if "action" in rec:
            if rec["action"] != label:
                raise _Diverged(
                    "reset",
                    f"a reset that applies the declared operator action {label!r}",
                    f"a reset that applied {rec['action']!r}",
                )
        elif rec.get("v") == 1:
            self.note(
                "v1 log: its resets do not name the operator action applied; each was checked "
                "by the controlled values it left"
            )
        if declared is not None:
            c.execute(run, declared, run.last)
        self.after_operator(rec, f"reset (applying {label or 'no operator action'})")

    def after_operator(self, rec: dict[str, Any], what: str) -> None:
        c, run = self.c, self.run
        logged = rec.get("controlled")
        if isinstance(logged, dict):
            for n in c.controlled:
                want = run.ctrl.get(n, _Unknown)
                if n not in logged:
                    continue
                got = logged[n]
                ok = (
                    want is _Unknown
                    or (isinstance(want, _Allowed) and want.holds(got))
                    or (not isinstance(want, _Allowed) and _same(got, want))
                )
                if not ok:
                    shown = want.text if isinstance(want, _Allowed) else _show(want)
                    raise _Diverged(
                        "reset",
                        f"{n} = {shown} after the {what}",
                        f"{n} = {_show(got)} recorded by the reset",
                    )
                if not isinstance(want, _Allowed) and want is not _Unknown:
                    continue
                if _is_num(got) or type(got) in (bool, str):
                    run.ctrl[n] = exact(got)
        run.mid = None  # the environment moved while the operator worked
        run.latched = False

    def completion(self, line: int, rec: dict[str, Any]) -> None:
        """A plant's report that the last executed function finished (``Gate.completed``)."""
        run = self.run
        fn, at = rec.get("function"), _time(rec.get("at"))
        if at is None or not isinstance(fn, str):
            raise _Diverged("record", "a completion record with a function and a time", "neither")
        if fn == self.c.halt and (run.last_exec is None or run.last_exec[0] != fn):
            return  # the halt the halt protocol ran: the measured-after rule counts allowed ones
        if run.last_exec is None or run.last_exec[0] != fn:
            last = "nothing" if run.last_exec is None else run.last_exec[0]
            raise _Diverged(
                "completion",
                f"a completion of the function executed last ({last})",
                f"a completion of {fn} at {rec.get('at')!r}",
            )
        if at < run.last_exec[1] - self.c.skew:
            raise _Diverged(
                "completion",
                f"a completion at or after {fn}'s decision at {float(run.last_exec[1])!r} "
                f"(less the clock skew {_show(self.c.skew)} s)",
                f"a completion at {rec.get('at')!r}",
            )
        run.finished = at

    def continuation(self, rec: dict[str, Any]) -> None:
        c, run = self.c, self.run
        self.counts["continuations"] += 1
        fn, t = rec.get("function"), _time(rec.get("time"))
        if t is None or not isinstance(fn, str):
            raise _Diverged("record", "a continuation record with a function and a time", "neither")
        self.monotone(t, f"a continuation of {fn}")
        progress = run.in_progress
        if (
            run.latched
            or progress is None
            or progress[0] != fn
            or progress[2] != rec.get("started")
        ):
            now = "nothing" if progress is None else f"{progress[0]} allowed at seq {progress[2]}"
            raise _Diverged(
                "continuation",
                f"a continuation of the function the gate allowed last ({now} in progress"
                + (", latched" if run.latched else "")
                + ")",
                f"a continuation of {fn} started at seq {rec.get('started')!r}",
            )
        ends = _time(rec.get("ends"))
        end = t if ends is None else max(t, ends)
        window = c.duration.get(fn)
        if window is None:
            raise _Diverged(
                "continuation",
                f"a continuation only of a function with a time.duration_s (not {fn})",
                f"a continuation of {fn}",
            )
        if end - progress[1] > window:
            raise _Diverged(
                "continuation",
                f"{fn}'s commands within its execution window: at most time.duration_s.{fn} = "
                f"{_show(window)} s after the decision at {float(progress[1])!r}",
                f"a command ending {_show(end - progress[1])} s after it",
            )
        raw = rec.get("state")
        state, why = c.shape(raw)
        if state is None:
            raise _Diverged("state", f"a continuation of {fn} judged on a valid state", why)
        assert isinstance(raw, dict)
        ts = Fraction(raw["timestamp"])
        if t - ts > c.max_age or ts - t > c.skew:
            raise _Diverged(
                "time",
                "a continuation judged on a state within time.max_state_age_s of it",
                f"timestamp {raw['timestamp']!r} at {float(t)!r}",
            )
        requires = c.continues.get(fn)
        if requires is not None and evaluate(requires, state) is not True:
            raise _Diverged(
                "continuation",
                f"the shield's requires for continuing {fn} to hold",
                _values(requires, state),
            )


def conform(log_path: str | os.PathLike[str], spec: Spec | str | os.PathLike[str]) -> ConformResult:
    """Check that the run an audit log records is a path of the proved system.

    Every allowed function's guard must hold in the logged state (evaluated exactly, with
    the reference evaluator); the next logged controlled values must be its effect (``set``:
    exactly; ``any``/``between``/``one_of``: within what it allows); the observed variables
    must obey the environment's rules between decisions where the log has both states; the
    times must respect the spec's ``time`` section (gate times and measured timestamps never
    decrease, a judged state is at most ``max_state_age_s`` old and ``max_clock_skew_s``
    ahead, and measured after the last allowed function finished: timestamp >= its decision
    time + its ``duration_s``); every rejection of an unlatched run must run the halt
    protocol; after a halt only the halt function passes until a reset; a reset must apply
    the declared operator action (:func:`declared_reset`); a continuation must continue the
    function allowed last, within its ``duration_s``, with the shield's ``requires`` holding.
    Invariants and ``only_if`` conditions that read only gate-visible variables must hold in
    every judged state. Rejections are never divergences (the gate may fail closed).

    Args:
        log_path: The JSONL audit log.
        spec: The spec it was made under (a loaded spec, a path or a registered id).

    Returns:
        The result: ``ok``, or the first divergent record (line, rule, expected, found),
        and what the log does not let be checked.

    Raises:
        ConformError: The log cannot be read, does not verify (``audit verify``), names
            a spec whose hash is not ``spec``'s, or holds a record of an unexpected shape.
        SpecError: ``spec`` cannot be loaded.

    Example:
        >>> import tempfile, pathlib, time
        >>> from medvla_safety.gate import Gate
        >>> log = pathlib.Path(tempfile.mkdtemp()) / "audit.jsonl"
        >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True, audit=log)
        >>> state = gate.state_for(gate.spec.example_state(), time.time())
        >>> _ = gate.check(state, "<think>t</think><answer>a</answer><function>E_STOP</function>")
        >>> gate.close()
        >>> conform(log, gate.spec).ok
        True
    """
    from medvla_safety.spec.load import load_spec

    loaded = load_spec(spec)
    path = Path(log_path)
    return _conform(_read(path), loaded, str(path))


def conform_records(
    records: Sequence[Mapping[str, Any]], spec: Spec, *, source: str = "<records>"
) -> ConformResult:
    """:func:`conform` for records held in memory (e.g. a ``MemoryAuditSink``'s).

    The records must chain as a log's lines do (``audit verify``).

    Raises:
        ConformError: The records do not verify, or name another spec.
    """
    lines = []
    for rec in records:
        try:
            lines.append((canonical(rec) + "\n").encode("ascii"))
        except (TypeError, ValueError) as exc:
            raise ConformError(f"{source}: a record that is not JSON ({exc})") from None
    _verified(lines, source)
    return _conform([dict(r) for r in records], spec, source)


@functools.lru_cache(maxsize=16)
def _checker(spec: Spec) -> _Checker:
    return _Checker(spec)


def _conform(records: list[dict[str, Any]], loaded: Spec, source: str) -> ConformResult:
    for i, rec in enumerate(records, start=1):
        named = rec.get("spec")
        if isinstance(named, dict) and named.get("sha256") != loaded.sha256:
            raise ConformError(
                f"line {i} of {source} was made under spec {named.get('id')} "
                f"{named.get('version')} (sha256 {str(named.get('sha256'))[:12]}…), not "
                f"{loaded.id} {loaded.version} (sha256 {loaded.sha256[:12]}…): pass the spec "
                "the log was made under"
            )
    walk = _Walk(_checker(loaded))
    divergence: Divergence | None = None
    read = 0
    for i, rec in enumerate(records, start=1):
        read = i
        try:
            walk.record(i, rec)
        except (KeyError, TypeError, ValueError, ZeroDivisionError, AttributeError) as exc:
            raise ConformError(
                f"line {i} of {source} cannot be checked (a record of an unexpected shape: "
                f"{type(exc).__name__}: {exc})"
            ) from None
        except _Diverged as d:
            seq = rec.get("seq")
            divergence = Divergence(
                line=i,
                seq=seq if type(seq) is int else None,
                rule=d.rule,
                expected=d.expected,
                found=d.found,
            )
            break
    return ConformResult(
        ok=divergence is None,
        log=source,
        spec_id=loaded.id,
        spec_sha256=loaded.sha256,
        records=read,
        divergence=divergence,
        unchecked=tuple(walk.notes),
        **walk.counts,
    )
