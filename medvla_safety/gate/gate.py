"""The runtime gate: between the model and the robot, failing closed.

``gate.check(state, proposal)`` runs two checks, as in the paper: (1) the action space — a
strict parse of the model's raw output must name one of the spec's functions; (2) the state —
the state is validated, then the function's compiled guard must hold. Anything else, including
any exception inside the gate, is a rejection. A rejection runs the halt protocol (E_STOP,
self-check, alarm, handover: hooks the embedding controller supplies) and latches the gate
until an operator resets it. Every decision is written to the audit log before it is returned.

The gate evaluates compiled guards and needs no solver at run time. Its answers are in
:mod:`~medvla_safety.gate.decision`, the halt protocol in :mod:`~medvla_safety.gate.halt` and
the reasons for a false guard in :mod:`~medvla_safety.gate.explain`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

from medvla_safety.audit.log import AuditSink, JsonlAuditLog
from medvla_safety.audit.records import completion_record, decision_record, reset_record
from medvla_safety.errors import AuditError, GateConfigError
from medvla_safety.expr.nodes import Expr, Lit
from medvla_safety.gate.decision import WORLD_MOVED, Check, Decision, HaltStep, Reason
from medvla_safety.gate.explain import GuardExplainer
from medvla_safety.gate.halt import HaltHooks, LoggingHaltHooks, run_halt
from medvla_safety.gate.monitor import Controlled, Monitor
from medvla_safety.gate.proposal import DEFAULT_MAX_CHARS, ParseFailure, Proposal, parse_proposal
from medvla_safety.gate.state import TIMESTAMP, StateValidator
from medvla_safety.spec.compiled import Spec

__all__ = ["Gate"]

log = logging.getLogger("medvla_safety.gate")

DEFAULT_MAX_STATE_AGE_S = 5.0
DEFAULT_MAX_FUTURE_S = 0.5


@dataclass
class _Runtime:
    guards: dict[str, Callable[[Mapping[str, Any]], bool]]
    functions: frozenset[str]
    function_list: tuple[str, ...]
    validator: StateValidator
    clock: Callable[[], float]
    max_chars: int
    explainer: GuardExplainer
    monitor: Monitor
    halt_always: bool


@dataclass(frozen=True)
class _LastAction:
    """What the gate last executed, and from when a state may be judged after it.

    ``ready`` is the earliest timestamp of a state measured after the action finished: its
    decision time plus its declared duration plus the clock skew (the gate's clock against the
    states' timestamps), or the completion time the plant reported on the states' clock.
    """

    function: str
    decided: float
    ready: Fraction  # exact: the sum of the decision time, the duration and the skew
    how: str

    @functools.cached_property
    def ready_float(self) -> float:
        """The smallest float at or after :attr:`ready` (a fast path for the comparison)."""
        from medvla_safety.expr.compile import float_above

        return float_above(self.ready)


class _Verdict(NamedTuple):
    """What the checks found: the function, the reasons, the state to record, the valid copy."""

    function: str | None
    reasons: tuple[Reason, ...]
    state: object
    valid: dict[str, Any] | None
    notes: tuple[Reason, ...] = ()
    halts: bool = True  # False: a world-moved rejection (nothing executes, nothing halts)


def _text(value: object) -> str:
    """``str(value)``, or a note that it cannot be printed; never raises."""
    try:
        return str(value)[:2000]
    except Exception:
        return f"<unprintable {type(value).__name__}>"


def _time_limits(spec: Spec, max_age: object, max_future: object) -> tuple[float, float]:
    """The gate's staleness and future limits: the spec's (its time base), or stricter.

    A state older than the spec's ``max_state_age_s`` is outside what the proof covers, and a
    timestamp further ahead than its ``max_clock_skew_s`` shows clocks disagreeing by more than
    it assumes; so a laxer limit is refused. The spec's exact values are rounded down to the
    float the gate compares with.
    """
    from fractions import Fraction

    from medvla_safety.expr.compile import float_below

    timing = spec.timing
    out: list[float] = []
    for name, value, key, fallback in (
        ("max_state_age_s", max_age, "max_state_age_s", DEFAULT_MAX_STATE_AGE_S),
        ("max_future_s", max_future, "max_clock_skew_s", DEFAULT_MAX_FUTURE_S),
    ):
        bound: Fraction | None = None if timing is None else getattr(timing, key)
        if value is None:
            out.append(fallback if bound is None else float_below(bound))
            continue
        if type(value) not in (int, float):
            raise GateConfigError(f"{name} must be a finite, non-negative number")
        assert isinstance(value, int | float)
        if not math.isfinite(value) or value < 0:
            raise GateConfigError(f"{name} must be a finite, non-negative number")
        if name == "max_state_age_s" and value == 0:
            raise GateConfigError("max_state_age_s must be greater than 0")
        if bound is not None and Fraction(value) > bound:
            raise GateConfigError(
                f"{name} = {value!r} is laxer than the spec's time.{key} = {float(bound)!r}: "
                f"the proof covers only that (a gate may be stricter, never laxer)"
            )
        out.append(float(value))
    return out[0], out[1]


def _reprove(spec: Spec) -> str:
    """Prove ``spec`` now; the content hash of the certificate made, or CertificateError."""
    from medvla_safety.errors import CertificateError
    from medvla_safety.prove import prove
    from medvla_safety.prove.certificate import Certificate, check_certificate

    report = prove(spec)
    bad = [r for r in report.results if r.verdict.value != "PROVED"]
    if bad:
        listing = "; ".join(f"{r.id}: {r.verdict.value} ({r.message})" for r in bad)
        raise CertificateError(
            f"re-proving {spec.id} {spec.version} at start-up: not every property is PROVED, "
            f"so the gate refuses to start: {listing}"
        )
    cert = Certificate.from_report(report)
    check_certificate(cert, spec.ref, [p.id for p in spec.properties])
    return cert.content_sha256


def _always_true(guard: Expr) -> bool:
    """True when ``guard`` is the literal ``true`` (it holds in every state, read or not)."""
    return isinstance(guard, Lit) and guard.value is True


class Gate:
    """The verified runtime gate. Build it with :meth:`from_spec`.

    Example:
        >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
        >>> state = {**gate.spec.example_state(), "timestamp": gate.clock()}
        >>> d = gate.check(state, "<think>x</think><answer>y</answer><function>E_STOP</function>")
        >>> d.allowed
        True
    """

    def __init__(
        self,
        spec: Spec,
        *,
        certificate_sha256: str | None,
        audit: AuditSink | None,
        hooks: HaltHooks | None,
        clock: Callable[[], float],
        max_state_age_s: float,
        max_future_s: float,
        max_proposal_chars: int,
    ) -> None:
        if max_proposal_chars <= 0:
            raise GateConfigError("max_proposal_chars must be positive")
        # a gate built directly is held to the spec's time base too
        max_state_age_s, max_future_s = _time_limits(spec, max_state_age_s, max_future_s)
        self.spec = spec
        self.certificate_sha256 = certificate_sha256
        self.audit = audit
        self.hooks: HaltHooks = hooks if hooks is not None else LoggingHaltHooks()
        self.clock = clock
        self._rt = _Runtime(
            guards=dict(spec.compiled_guards),
            functions=frozenset(spec.function_names),
            function_list=spec.function_names,
            validator=StateValidator(spec, max_age_s=max_state_age_s, max_future_s=max_future_s),
            clock=clock,
            max_chars=max_proposal_chars,
            explainer=GuardExplainer(spec),  # the reasons compiled now, not on a rejection
            monitor=Monitor(spec),
            halt_always=_always_true(spec.functions[spec.task.halt].guard),
        )
        self._runtime = Controlled(spec)
        # the operator action the spec declares for a reset (task.reset), applied by label
        reset = spec.task.reset
        self._reset_label: str | None = None if reset is None else spec.operator[reset].label
        self._fresh = True
        self._last_clock = -math.inf
        timing = spec.timing
        self._durations: dict[str, Fraction] = {} if timing is None else dict(timing.duration_s)
        self._skew = Fraction(0) if timing is None else timing.max_clock_skew_s
        self._last_action: _LastAction | None = None
        self._lock = threading.Lock()
        self._seq = audit.last_sequence if audit is not None else 0
        self._opened = self._seq + 1  # this gate's first record: a new run in the log
        self._latched: tuple[Reason, ...] | None = None

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_spec(
        cls,
        spec: Spec | str | os.PathLike[str] | Mapping[str, Any],
        certificate: str | os.PathLike[str] | Any = None,
        *,
        allow_unverified: bool = False,
        audit: AuditSink | str | os.PathLike[str] | None = None,
        fsync: bool = False,
        audit_key: bytes | None = None,
        hooks: HaltHooks | None = None,
        clock: Callable[[], float] = time.time,
        max_state_age_s: float | None = None,
        max_future_s: float | None = None,
        max_proposal_chars: int = DEFAULT_MAX_CHARS,
        reprove: bool = False,
        certificate_key: bytes | None = None,
    ) -> Gate:
        """Build a gate for ``spec``, refusing when the certificate does not prove it.

        Args:
            spec: A loaded spec, a path, a registered id, or a mapping.
            certificate: The proof certificate (path or
                :class:`~medvla_safety.prove.certificate.Certificate`) from
                ``medvla-safety prove SPEC --certificate FILE``.
            allow_unverified: Development opt-out: build without a certificate. Logged loudly;
                every decision records that the gate was unverified.
            reprove: Prove the spec again now (Z3; about a second for the shipped spec) and
                refuse to start unless every property and built-in check is PROVED: for users
                who trust no file. Without a certificate, the gate records the hash of the
                certificate this proof makes; with one, both must prove the spec.
            certificate_key: The user's signing key (at least 16 bytes, e.g. from
                :func:`~medvla_safety.audit.read_key`): the certificate must be signed with it
                (``medvla-safety certify CERT --sign``); an unsigned or forged one is refused.
            audit: An :class:`~medvla_safety.audit.AuditSink` or a path for a JSONL log.
                None means decisions are not audited (logged as a warning).
            fsync: With a path for ``audit``: fsync after every record.
            audit_key: With a path for ``audit``: the key that signs the log (at least 16
                bytes, e.g. from :func:`~medvla_safety.audit.read_key`).
            hooks: The halt protocol's hooks (default: log only).
            clock: The clock states' timestamps are compared with.
            max_state_age_s: Older states are rejected as stale. Default: the spec's
                ``time.max_state_age_s`` (what the proof assumes), or 5 s for a spec without
                a time section; a value above the spec's is refused.
            max_future_s: States timestamped further ahead than this are rejected. Default:
                the spec's ``time.max_clock_skew_s``, or 0.5 s without a time section; a value
                above the spec's is refused.
            max_proposal_chars: Longer proposals are rejected as oversized.

        Raises:
            SpecError: The spec is invalid.
            CertificateError: The certificate is missing, altered, for another spec, does
                not prove every property, or is not signed with ``certificate_key``; or, with
                ``reprove``, the spec does not prove now.
            GateConfigError: No certificate and no opt-out, or bad settings (a staleness or
                future limit laxer than the spec's time section).
        """
        from medvla_safety.spec.load import load_spec

        loaded = load_spec(spec)
        max_state_age_s, max_future_s = _time_limits(loaded, max_state_age_s, max_future_s)
        if certificate_key is not None and certificate is None:
            raise GateConfigError(
                "certificate_key needs a certificate to verify (pass certificate=FILE)"
            )
        cert_hash: str | None = None
        if reprove:
            cert_hash = _reprove(loaded)
        if certificate is None:
            if cert_hash is None and not allow_unverified:
                raise GateConfigError(
                    f"no proof certificate for {loaded.id}: run 'medvla-safety prove SPEC "
                    "--certificate FILE' and pass certificate=FILE, or pass "
                    "allow_unverified=True for development only"
                )
            if cert_hash is None:
                log.critical(
                    "UNVERIFIED GATE: %s %s (sha256 %s) is enforced without a proof "
                    "certificate; do not use this near a patient",
                    loaded.id,
                    loaded.version,
                    loaded.sha256[:12],
                )
        else:
            from medvla_safety.prove.certificate import Certificate, check_certificate

            if isinstance(certificate, Certificate):
                cert = certificate
                if certificate_key is not None:
                    cert.check_signature(certificate_key)
            else:
                cert = Certificate.read(Path(certificate), key=certificate_key)
            check_certificate(cert, loaded.ref, [p.id for p in loaded.properties])
            cert_hash = cert.content_sha256
        if type(max_proposal_chars) is not int or max_proposal_chars <= 0:
            raise GateConfigError("max_proposal_chars must be a positive int")
        sink: AuditSink | None
        if audit is None:
            log.warning("gate for %s has no audit log: decisions are not recorded", loaded.id)
            sink = None
        elif isinstance(audit, str | os.PathLike):
            sink = JsonlAuditLog(audit, fsync=fsync, key=audit_key)
        elif audit_key is not None:
            raise GateConfigError("audit_key needs a path for audit (a sink holds its own key)")
        else:
            sink = audit
        return cls(
            loaded,
            certificate_sha256=cert_hash,
            audit=sink,
            hooks=hooks,
            clock=clock,
            max_state_age_s=max_state_age_s,
            max_future_s=max_future_s,
            max_proposal_chars=max_proposal_chars,
        )

    # ---- queries ------------------------------------------------------------------------
    @property
    def verified(self) -> bool:
        """True when the gate was built from a matching proof certificate."""
        return self.certificate_sha256 is not None

    @property
    def latched(self) -> bool:
        """True after a rejection, until :meth:`reset`."""
        return self._latched is not None

    @property
    def max_state_age_s(self) -> float:
        """States older than this many seconds are rejected as stale."""
        return float(self._rt.validator.max_age_s)

    @property
    def functions(self) -> tuple[str, ...]:
        """The spec's action space."""
        return self._rt.function_list

    def validate(self, state: object) -> Reason | None:
        """None when ``state`` is valid now (fields, types, domains, age), else why not.

        The controlled variables are not compared with the gate's run here (see :meth:`check`).
        """
        now, clock_problem = self._read_clock(advance=False)
        snap, problem = self._rt.validator.snapshot(state)
        if problem is None and snap is not None:
            if clock_problem is not None:
                return clock_problem
            problem = self._rt.validator.check(snap, now)
        if problem is None:
            return None
        return Reason(Check.STATE, problem.code, problem.message)

    def allowed(self, state: Mapping[str, Any]) -> frozenset[str]:
        """F(s): the functions whose guards hold in ``state``.

        An invalid state, or a latched gate, allows nothing but what the gate would let
        through: nothing for an invalid state, only functions enabled in the state that the
        latch permits (E_STOP) for a latched gate.
        """
        try:
            now, clock_problem = self._read_clock(advance=False)
            snap, problem = self._rt.validator.snapshot(state)
            if problem is not None or snap is None or clock_problem is not None:
                return frozenset()
            if self._rt.validator.check(snap, now) is not None:
                return frozenset()
            if self._before_last_action(snap) is not None:
                return frozenset()
            out = frozenset(n for n, g in self._rt.guards.items() if g(snap))
            if self._latched is not None:
                out = out & {self.spec.task.halt}
            return out
        except Exception:
            log.exception("gate.allowed failed; allowing nothing")
            return frozenset()

    # ---- the decision -------------------------------------------------------------------
    def check(
        self,
        state: Mapping[str, Any],
        proposal: str | Proposal,
        *,
        shown: Mapping[str, Any] | None = None,
        latency_s: float | None = None,
    ) -> Decision:
        """Decide whether ``proposal`` may execute in ``state``.

        ``state`` is read once, into a plain copy of exact values; everything after reads only
        the copy. Its controlled variables must agree with the gate's own (the gate applies the
        effects of what it allowed), and the spec's monitored assumptions must hold.

        Decide, then check fresh: pass the state measured after the proposer answered as
        ``state`` and the one it was shown as ``shown``. Both are recorded. When the function's
        guard held in ``shown`` but fails in ``state`` (and nothing else is wrong), the
        rejection is ``state/world-moved``: nothing executes and the halt protocol does not
        run (no latch), so the controller may ask again on the fresh state.

        Args:
            state: Every observed and controlled variable of the spec, plus ``timestamp``.
            proposal: The model's raw output, or a :class:`Proposal` (its raw text is parsed
                again; the parsed fields are never trusted).
            shown: The state the proposer was shown (recorded; judged only for world-moved).
            latency_s: The decision latency (shown → answer), recorded.

        Returns:
            A :class:`Decision`; never raises for bad input.
        """
        with self._lock:
            self._seq += 1
            self._fresh = False
            seq = self._seq
            now, clock_problem = self._read_clock(advance=True)
            raw: object = proposal.raw if isinstance(proposal, Proposal) else proposal
            try:
                verdict = self._decide(
                    state,
                    proposal,
                    now,
                    clock_problem,
                    latched=self._latched is not None,
                    live=True,
                )
                if shown is not None and verdict.reasons and self._latched is None:
                    verdict = self._moved(verdict, shown)
            except Exception as exc:
                log.exception("internal error in gate.check; rejecting")
                reason = Reason(Check.INTERNAL, "exception", f"{type(exc).__name__}: {_text(exc)}")
                verdict = _Verdict(None, (reason,), None, None)
            if shown is None:
                return self._finish(seq, now, verdict, raw)
            return self._finish(seq, now, verdict, raw, (shown, latency_s))

    def _moved(self, verdict: _Verdict, shown: Mapping[str, Any]) -> _Verdict:
        """``verdict`` as world-moved when only the guard failed and it held in ``shown``."""
        function = verdict.function
        if function is None or any(r.check is not Check.GUARD for r in verdict.reasons):
            return verdict
        try:  # the state shown must be a valid state of the spec (its age aside)
            snap, problem = self._rt.validator.snapshot(shown)
            if problem is not None or snap is None:
                return verdict
            if self._rt.validator.check(snap, float(snap[TIMESTAMP])) is not None:
                return verdict
            if not self._rt.guards[function](snap):
                return verdict
        except Exception:  # a state shown that cannot be judged: the rejection stands as it is
            return verdict
        moved = Reason(
            Check.STATE,
            WORLD_MOVED,
            f"{function} was allowed in the state shown to the proposer (measured at "
            f"{snap.get(TIMESTAMP)!r}) but not in the state measured after its answer: "
            "nothing executes and nothing halts; ask again on the fresh state",
        )
        return verdict._replace(reasons=(moved, *verdict.reasons), halts=False)

    def evaluate(
        self, state: Mapping[str, Any], proposal: str | Proposal, *, all_reasons: bool = True
    ) -> Decision:
        """Judge ``proposal`` as an unlatched gate would, without side effects.

        No halt protocol, no latch, no audit record, sequence 0, and the state's controlled
        variables taken as given (no run is tracked, no assumption monitored): for fuzzing and
        what-if analysis, never for deciding what a robot executes (use :meth:`check`).
        ``all_reasons=False`` stops at the first failing guard condition (faster).
        """
        now, clock_problem = self._read_clock(advance=False)
        try:
            verdict = self._decide(
                state,
                proposal,
                now,
                clock_problem,
                latched=False,
                live=False,
                all_reasons=all_reasons,
            )
        except Exception as exc:  # an internal failure is a rejection
            reason = Reason(Check.INTERNAL, "exception", f"{type(exc).__name__}: {_text(exc)}")
            verdict = _Verdict(None, (reason,), None, None)
        return Decision(
            allowed=not verdict.reasons,
            function=verdict.function,
            reasons=verdict.reasons,
            sequence=0,
            spec=self.spec.ref,
            certificate_sha256=self.certificate_sha256,
            notes=verdict.notes,
        )

    def reject(self, state: Mapping[str, Any], reason: Reason, raw: object = "") -> Decision:
        """Record a rejection decided outside the gate (a proposer timeout, a stale answer).

        Runs the halt protocol and latches exactly as a failed check would.
        """
        with self._lock:
            self._seq += 1
            self._fresh = False
            now, clock_problem = self._read_clock(advance=True)
            snap: dict[str, Any] | None = None
            valid: dict[str, Any] | None = None
            try:
                snap, problem = self._rt.validator.snapshot(state)
                if (
                    snap is not None
                    and problem is None
                    and clock_problem is None
                    and self._rt.validator.check(snap, now) is None
                ):
                    valid = snap
            except Exception:  # the rejection stands; the state is recorded as unreadable
                snap = None
            verdict = _Verdict(None, (reason,), snap if snap is not None else state, valid)
            return self._finish(self._seq, now, verdict, raw)

    def _finish(
        self,
        seq: int,
        now: float,
        verdict: _Verdict,
        raw: object,
        shown: tuple[Mapping[str, Any], float | None] | None = None,
    ) -> Decision:
        reasons = verdict.reasons
        halt: tuple[HaltStep, ...] = ()
        interrupted: list[BaseException] = []
        halt_fn = self.spec.task.halt
        if self._latched is None and (reasons or verdict.notes) and verdict.halts:
            # the latch is set before any hook runs: an interrupted hook cannot leave it clear
            self._latched = reasons or verdict.notes
            halt = run_halt(self.hooks, self._latched, interrupted)
        decision = Decision(
            allowed=not reasons,
            function=verdict.function,
            reasons=reasons,
            sequence=seq,
            spec=self.spec.ref,
            certificate_sha256=self.certificate_sha256,
            halt=halt,
            time=now,
            notes=verdict.notes,
        )
        decision = self._record(decision, verdict.state, raw, interrupted, shown)
        # the gate's run follows what was executed: the allowed function, else the halt
        # function when the halt protocol ran, else nothing (the environment moved alone)
        if decision.allowed:
            assert decision.function is not None
            if decision.function == halt_fn and self._latched is None:
                self._latched = (Reason(Check.LATCHED, "halted", f"{halt_fn} was executed"),)
            self._runtime.execute(decision.function, verdict.valid)
            self._executed(decision.function, now)
        elif decision.halt:
            self._runtime.execute(halt_fn, verdict.valid)
            self._executed(halt_fn, now)
        else:
            self._runtime.stutter(verdict.valid)
        if interrupted:
            raise interrupted[0]
        return decision

    def _executed(self, function: str, now: float) -> None:
        """``function`` was executed on a decision at ``now``: later states must follow it."""
        if not math.isfinite(now):
            now = self._last_clock  # an unreadable clock: the last good reading
            if not math.isfinite(now):
                return  # no reading yet: nothing this run measured came before it
        duration = self._durations.get(function, Fraction(0))
        ready = Fraction(now) + duration + self._skew
        how = (
            f"its decision at {now!r} + its duration {float(duration)!r} s + the clock skew "
            f"{float(self._skew)!r} s"
        )
        self._last_action = _LastAction(function, now, ready, how)

    def _before_last_action(self, snap: Mapping[str, Any]) -> Reason | None:
        """Why ``snap`` (a valid snapshot) was measured before the last action finished."""
        last = self._last_action
        if last is None:
            return None
        ts = snap[TIMESTAMP]
        if ts >= last.ready_float or Fraction(ts) >= last.ready:
            return None
        return Reason(
            Check.STATE,
            "before-last-action",
            f"the state was measured at {ts!r}, before {last.function} (allowed at "
            f"{last.decided!r}) had finished: a state is judged only when measured at or "
            f"after {float(last.ready)!r} ({last.how}); measure again after the execution",
        )

    def completed(self, function: str, *, at: float) -> None:
        """The plant reports that the last executed function finished at ``at``.

        ``at`` is on the clock of the states' timestamps; the next state is judged only when
        measured at or after it (instead of the decision time + the function's declared
        ``time.duration_s`` + the clock skew, the rule without a report). Audited: a
        ``completion`` record is written before the report counts, so ``conform`` checks the
        run against it; a report that cannot be recorded raises and the gate's own rule
        stands.

        Args:
            function: The function the gate last executed (an allowed one, or the halt
                function the halt protocol ran).
            at: When it finished (seconds, a finite number, not before its decision less the
                clock skew).

        Raises:
            GateConfigError: Nothing was executed, ``function`` is not the last executed
                function, or ``at`` is not a finite number or lies before the decision.
            AuditError: The completion record could not be written (the report is dropped).

        Example:
            >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
            >>> t = gate.clock()
            >>> state = {**gate.spec.example_state(), "timestamp": t}
            >>> raw = "<think>x</think><answer>y</answer><function>E_STOP</function>"
            >>> gate.check(state, raw).allowed
            True
            >>> gate.completed("E_STOP", at=gate.clock())
        """
        if type(at) is int:
            at = float(at)
        if type(at) is not float or not math.isfinite(at):
            raise GateConfigError(f"completed: at must be a finite number, not {_text(at)}")
        with self._lock:
            last = self._last_action
            if last is None:
                raise GateConfigError(
                    f"completed({function!r}): the gate has executed nothing in this run"
                )
            if function != last.function:
                raise GateConfigError(
                    f"completed({function!r}): the last function the gate executed is "
                    f"{last.function!r} (report the completion of that one)"
                )
            if Fraction(at) < Fraction(last.decided) - self._skew:
                raise GateConfigError(
                    f"completed({function!r}, at={at!r}): that is before its decision at "
                    f"{last.decided!r} (less the clock skew {float(self._skew)!r} s)"
                )
            if self.audit is not None:
                # recorded before it counts: conform then checks the run against the report
                record = completion_record(
                    time=self.clock(),
                    spec=self.spec.ref,
                    function=function,
                    at=at,
                    opened=self._opened,
                )
                try:
                    self.audit.append(record)
                except Exception as exc:
                    raise AuditError(
                        f"completion of {function} not recorded ({_text(exc)}); the gate keeps "
                        "its own rule (decision + duration + clock skew)"
                    ) from None
            self._last_action = _LastAction(
                last.function, last.decided, Fraction(at), f"its completion reported at {at!r}"
            )

    def _read_clock(self, *, advance: bool) -> tuple[float, Reason | None]:
        try:
            t = self._rt.clock()
            if type(t) is int:
                t = float(t)
        except Exception as exc:
            return math.nan, Reason(Check.STATE, "bad-clock", f"the clock failed: {_text(exc)}")
        if type(t) is not float or not math.isfinite(t):
            shown = _text(t) if type(t) is float else type(t).__name__
            return math.nan, Reason(
                Check.STATE, "bad-clock", f"the clock read {shown}, not a finite float"
            )
        if t < self._last_clock:
            return t, Reason(
                Check.STATE,
                "clock-backwards",
                f"the clock went backwards ({t!r} after {self._last_clock!r})",
            )
        if advance:
            self._last_clock = t
        return t, None

    def _decide(
        self,
        state: Mapping[str, Any],
        proposal: str | Proposal,
        now: float,
        clock_problem: Reason | None,
        *,
        latched: bool,
        live: bool,
        all_reasons: bool = True,
    ) -> _Verdict:
        rt = self._rt
        # the state, read once: everything below reads only the copy
        snap, shape = rt.validator.snapshot(state)
        problem: Reason | None = None
        if shape is not None:
            problem = Reason(Check.STATE, shape.code, shape.message)
        elif clock_problem is not None:
            problem = clock_problem
        else:
            assert snap is not None
            found = rt.validator.check(snap, now)
            if found is not None:
                problem = Reason(Check.STATE, found.code, found.message)
            elif live:
                problem = self._before_last_action(snap)
        recorded: object = snap if snap is not None else state
        valid = snap if problem is None else None
        # check 1: the action space
        if isinstance(proposal, Proposal):
            parsed = parse_proposal(proposal.raw, rt.functions, max_chars=rt.max_chars)
            if isinstance(parsed, Proposal) and parsed.function != proposal.function:
                reason = Reason(
                    Check.ACTION_SPACE,
                    "inconsistent-proposal",
                    f"the proposal says {proposal.function!r} but its raw text "
                    f"names {parsed.function!r}",
                )
                return _Verdict(None, (reason,), recorded, valid)
        else:
            parsed = parse_proposal(proposal, rt.functions, max_chars=rt.max_chars)
        if isinstance(parsed, ParseFailure):
            reason = Reason(Check.ACTION_SPACE, parsed.code, parsed.message)
            return _Verdict(None, (reason,), recorded, valid)
        function = parsed.function
        halt = self.spec.task.halt
        if live and problem is None and not (latched and function != halt):
            # the run: the gate's own controlled variables, and the monitored assumptions
            assert snap is not None
            problem = self._runtime.compare(snap) or rt.monitor.check(
                snap, self._runtime.mid, self._runtime.skip
            )
        # check 2a: the state (the halt function, when its guard is `true`, always passes)
        if problem is not None:
            if function == halt and rt.halt_always:
                return _Verdict(function, (), recorded, None, (problem,))
            return _Verdict(function, (problem,), recorded, None)
        assert snap is not None
        # the latch: after a rejection only the halt function passes, until an operator reset
        if latched and function != halt:
            reason = Reason(
                Check.LATCHED,
                "awaiting-reset",
                f"the gate is halted after a rejection; only {halt} is "
                "allowed until an operator reset",
            )
            return _Verdict(function, (reason,), snap, snap)
        # check 2b: the compiled guard
        if rt.guards[function](snap):
            return _Verdict(function, (), snap, snap)
        return _Verdict(function, rt.explainer.reasons(function, snap, all_reasons), snap, snap)

    def _record(
        self,
        decision: Decision,
        state: object,
        raw: object,
        interrupted: list[BaseException],
        shown: tuple[Mapping[str, Any], float | None] | None = None,
    ) -> Decision:
        if self.audit is None:
            return decision
        try:
            extra: dict[str, Any] = (
                {} if shown is None else {"shown": shown[0], "latency_s": shown[1]}
            )
            record = decision_record(
                seq=decision.sequence,
                time=decision.time,
                spec=decision.spec,
                certificate=decision.certificate_sha256,
                state=state,
                proposal=raw,
                decision=decision.to_json(),
                max_text=4 * self._rt.max_chars,
                opened=self._opened,
                **extra,
            )
            self.audit.append(record)
            return decision
        except Exception as exc:
            log.critical("audit write failed (%s); rejecting", exc)
            reasons = (*decision.reasons, Reason(Check.AUDIT, "write-failed", _text(exc)))
            halt = decision.halt
            if self._latched is None or decision.allowed:
                self._latched = reasons
                halt = run_halt(self.hooks, reasons, interrupted)
            return dataclasses.replace(decision, allowed=False, reasons=reasons, halt=halt)

    # ---- the operator -------------------------------------------------------------------
    def reset(self, *, operator: str, reason: str) -> int:
        """Clear the latch after a handover; recorded in the audit log.

        The operator action the spec declares for a reset (``task.reset``; by default the one
        named ``reset``, when there is one) is applied to the gate's controlled variables, and
        the next state is not judged against a transition rule (the environment moved while the
        operator worked); ``prove`` checks that every such state satisfies the proved state
        properties (``wf:reset-keeps-invariants``). The rule that a state is measured after the
        last executed function finished still holds (see :meth:`completed`).

        Args:
            operator: Who resets (a non-empty name or id).
            reason: Why (non-empty).

        Returns:
            The sequence number of the reset record.

        Raises:
            GateConfigError: For an empty operator or reason.
            AuditError: When the reset cannot be recorded (the latch then stays set).
        """
        return self._operator(operator, reason, restart=False)

    def restart(self, *, operator: str, reason: str) -> int:
        """Start a new run: the latch cleared, the controlled variables at their initial values.

        Recorded in the audit log like :meth:`reset` (with ``restart: true``); for a new
        episode or a new patient, never to get past a rejection in the middle of a run.

        Raises:
            GateConfigError: For an empty operator or reason.
            AuditError: When the restart cannot be recorded (the gate is then unchanged).
        """
        return self._operator(operator, reason, restart=True)

    def _operator(self, operator: str, reason: str, *, restart: bool) -> int:
        for label, value in (("operator", operator), ("reason", reason)):
            if type(value) is not str or not value.strip() or len(value) > 500:
                raise GateConfigError(f"reset needs a non-empty {label} (at most 500 characters)")
        with self._lock:
            runtime = self._runtime
            saved = (dict(runtime.values), dict(runtime.pending), runtime.mid, runtime.skip)
            saved_lost, saved_held = runtime.lost, dict(runtime.held)
            if restart:
                runtime.restart()
            else:
                runtime.reset(self._reset_label)
            self._seq += 1
            now, _ = self._read_clock(advance=True)
            record = reset_record(
                seq=self._seq,
                time=now,
                spec=self.spec.ref,
                operator=operator,
                reason=reason,
                cleared=[r.to_json() for r in self._latched or ()],
                restart=restart,
                controlled=runtime.values,
                action=None if restart else self._reset_label,
                opened=self._opened,
            )
            if self.audit is not None:
                try:
                    self.audit.append(record)
                except Exception as exc:
                    runtime.values, runtime.pending, runtime.mid, runtime.skip = saved
                    runtime.lost, runtime.held = saved_lost, saved_held
                    raise AuditError(f"reset not recorded, latch kept: {exc}") from None
            self._latched = None
            self._fresh = restart
            if restart:
                self._last_action = None  # a new run: nothing of the old one is in progress
            # a reset keeps the rule for the last executed function: its effects on the gate's
            # controlled variables need no measurement, and wf:reset-keeps-invariants proves
            # every state property for whatever the operator left the observed ones at
            log.warning("gate %s by %s: %s", "restart" if restart else "reset", operator, reason)
            return self._seq

    @property
    def controlled(self) -> dict[str, Any]:
        """The gate's own controlled variables (a copy); a pending one is absent."""
        with self._lock:
            return dict(self._runtime.values)

    def state_for(self, measured: Mapping[str, object], timestamp: float) -> dict[str, Any]:
        """The state to check: the measured variables, the gate's controlled ones, the time.

        The gate owns the run: it applies the effects of what it executes, so a controller
        passes only what the plant measured and when. A controlled variable left pending by a
        nondeterministic effect is taken from ``measured`` when measured there.

        Args:
            measured: The observed variables, as perception measured them.
            timestamp: When they were measured, on the gate's clock.

        Example:
            >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
            >>> state = gate.state_for({"camera_ok": True}, 12.5)
            >>> state["rounds_used"], state["camera_ok"], state["timestamp"]
            (0, True, 12.5)
        """
        with self._lock:
            return self._runtime.state_for(measured, timestamp)

    @property
    def at_start(self) -> bool:
        """True before the first decision, and after :meth:`restart`."""
        return self._fresh

    def close(self) -> None:
        """Close the audit sink."""
        if self.audit is not None:
            self.audit.close()
