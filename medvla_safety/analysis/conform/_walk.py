"""One pass over an audit log's records, keeping the model of the run (:mod:`.model`)."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any, Final

from medvla_safety.analysis.conform._model import (
    UNKNOWN_VALUE,
    UNUSABLE_CHECKS,
    Allowed,
    Diverged,
    RunState,
    StepChecker,
    is_num,
    same,
    show,
    values_of,
)
from medvla_safety.errors import ConformError
from medvla_safety.runtime.audit.verify import verify_lines
from medvla_safety.runtime.expr.reference import evaluate, exact

# ---- reading the log ---------------------------------------------------------------------

HALT_FIRST: Final = "e_stop"


def world_moved(reasons: list[Any]) -> bool:
    """True for a ``state/world-moved`` rejection: that reason, then only the guard's."""
    pairs = [(r.get("check"), r.get("code")) for r in reasons if isinstance(r, dict)]
    return (
        len(pairs) == len(reasons) > 1
        and pairs[0] == ("state", "world-moved")
        and all(check == "guard" for check, _ in pairs[1:])
    )


def time_of(value: object) -> Fraction | None:
    if isinstance(value, int | float) and is_num(value):
        return Fraction(value)
    return None


def read_log(path: Path) -> list[dict[str, Any]]:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConformError(f"cannot read the audit log {path}: {exc}") from None
    lines = data.split(b"\n")
    raw = [line + b"\n" for line in lines[:-1]] + ([lines[-1]] if lines[-1] else [])
    verified(raw, f"the audit log {path}")
    # verified: every line is the canonical JSON of a record (parse_record accepted it)
    return [json.loads(line) for line in raw]


def verified(lines: list[bytes], source: str) -> None:
    verified = verify_lines(lines)
    if not verified.ok:
        p = verified.problem
        assert p is not None
        raise ConformError(
            f"{source} does not verify ({p.kind} record at line {p.line}: {p.message}): "
            "conform checks intact logs; run 'medvla-safety audit verify'"
        )


class LogWalk:
    """One pass over the records."""

    def __init__(self, checker: StepChecker) -> None:
        self.c = checker
        self.run = RunState(ctrl=dict(checker.initial))
        for n in checker.controlled:
            self.run.ctrl.setdefault(n, UNKNOWN_VALUE)
        self.counts = {"decisions": 0, "allowed": 0, "resets": 0, "continuations": 0}
        self.notes: list[str] = []

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def monotone(self, t: Fraction, what: str) -> None:
        run = self.run
        if run.last_time is not None and t < run.last_time:
            raise Diverged(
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
            run.ctrl.setdefault(n, UNKNOWN_VALUE)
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
            run.ctrl = dict.fromkeys(self.c.controlled, UNKNOWN_VALUE)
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
        t = time_of(rec.get("time"))
        if not isinstance(dec, dict) or t is None:
            raise Diverged("record", "a decision record with a decision and a time", "neither")
        fn, raw = dec.get("function"), rec.get("state")
        state, why = c.shape(raw)
        if dec.get("allowed") is not True:
            self.rejected(dec, raw, state)
            return
        self.counts["allowed"] += 1
        if fn not in c.spec.functions:
            raise Diverged(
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
                raise Diverged(
                    "latch",
                    f"only {c.halt} after a halt, until an operator reset",
                    f"{fn} allowed while the run is latched",
                )
            if state is None:
                raise Diverged("state", f"{fn} allowed on a valid state of the spec", why)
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
        if world_moved(reasons) and not run.latched and not dec.get("halt"):
            # decide, then check fresh (schema 3): the guard failed on the state measured
            # after the answer; nothing executed and nothing halted: the environment moved
            if state is not None:
                assert isinstance(raw, dict)
                c.compare(run, raw, adopt=True)
            run.in_progress = None
            c.stutter(run, state)
            return
        usable = state if state is not None and not checks & UNUSABLE_CHECKS else None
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
        if first != HALT_FIRST:
            raise Diverged(
                "halt",
                f"a rejection followed by the halt protocol ({HALT_FIRST}, self_check, alarm, "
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
        t = time_of(rec.get("time"))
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
                raise Diverged(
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
                want = run.ctrl.get(n, UNKNOWN_VALUE)
                if n not in logged:
                    continue
                got = logged[n]
                ok = (
                    want is UNKNOWN_VALUE
                    or (isinstance(want, Allowed) and want.holds(got))
                    or (not isinstance(want, Allowed) and same(got, want))
                )
                if not ok:
                    shown = want.text if isinstance(want, Allowed) else show(want)
                    raise Diverged(
                        "reset",
                        f"{n} = {shown} after the {what}",
                        f"{n} = {show(got)} recorded by the reset",
                    )
                if not isinstance(want, Allowed) and want is not UNKNOWN_VALUE:
                    continue
                if is_num(got) or type(got) in (bool, str):
                    run.ctrl[n] = exact(got)
        run.mid = None  # the environment moved while the operator worked
        run.latched = False

    def completion(self, line: int, rec: dict[str, Any]) -> None:
        """A plant's report that the last executed function finished (``Gate.completed``)."""
        run = self.run
        fn, at = rec.get("function"), time_of(rec.get("at"))
        if at is None or not isinstance(fn, str):
            raise Diverged("record", "a completion record with a function and a time", "neither")
        if fn == self.c.halt and (run.last_exec is None or run.last_exec[0] != fn):
            return  # the halt the halt protocol ran: the measured-after rule counts allowed ones
        if run.last_exec is None or run.last_exec[0] != fn:
            last = "nothing" if run.last_exec is None else run.last_exec[0]
            raise Diverged(
                "completion",
                f"a completion of the function executed last ({last})",
                f"a completion of {fn} at {rec.get('at')!r}",
            )
        if at < run.last_exec[1] - self.c.skew:
            raise Diverged(
                "completion",
                f"a completion at or after {fn}'s decision at {float(run.last_exec[1])!r} "
                f"(less the clock skew {show(self.c.skew)} s)",
                f"a completion at {rec.get('at')!r}",
            )
        run.finished = at

    def continuation(self, rec: dict[str, Any]) -> None:
        c, run = self.c, self.run
        self.counts["continuations"] += 1
        fn, t = rec.get("function"), time_of(rec.get("time"))
        if t is None or not isinstance(fn, str):
            raise Diverged("record", "a continuation record with a function and a time", "neither")
        self.monotone(t, f"a continuation of {fn}")
        progress = run.in_progress
        if (
            run.latched
            or progress is None
            or progress[0] != fn
            or progress[2] != rec.get("started")
        ):
            now = "nothing" if progress is None else f"{progress[0]} allowed at seq {progress[2]}"
            raise Diverged(
                "continuation",
                f"a continuation of the function the gate allowed last ({now} in progress"
                + (", latched" if run.latched else "")
                + ")",
                f"a continuation of {fn} started at seq {rec.get('started')!r}",
            )
        ends = time_of(rec.get("ends"))
        end = t if ends is None else max(t, ends)
        window = c.duration.get(fn)
        if window is None:
            raise Diverged(
                "continuation",
                f"a continuation only of a function with a time.duration_s (not {fn})",
                f"a continuation of {fn}",
            )
        if end - progress[1] > window:
            raise Diverged(
                "continuation",
                f"{fn}'s commands within its execution window: at most time.duration_s.{fn} = "
                f"{show(window)} s after the decision at {float(progress[1])!r}",
                f"a command ending {show(end - progress[1])} s after it",
            )
        raw = rec.get("state")
        state, why = c.shape(raw)
        if state is None:
            raise Diverged("state", f"a continuation of {fn} judged on a valid state", why)
        assert isinstance(raw, dict)
        ts = Fraction(raw["timestamp"])
        if t - ts > c.max_age or ts - t > c.skew:
            raise Diverged(
                "time",
                "a continuation judged on a state within time.max_state_age_s of it",
                f"timestamp {raw['timestamp']!r} at {float(t)!r}",
            )
        requires = c.continues.get(fn)
        if requires is not None and evaluate(requires, state) is not True:
            raise Diverged(
                "continuation",
                f"the shield's requires for continuing {fn} to hold",
                values_of(requires, state),
            )
