"""The runtime gate: between the model and the robot, failing closed.

``gate.check(state, proposal)`` runs two checks, as in the paper: (1) the action space — a
strict parse of the model's raw output must name one of the spec's functions; (2) the state —
the state is validated, then the function's compiled guard must hold. Anything else, including
any exception inside the gate, is a rejection. A rejection runs the halt protocol (E_STOP,
self-check, alarm, handover: hooks the embedding controller supplies) and latches the gate
until an operator resets it. Every decision is written to the audit log before it is returned.

The gate evaluates compiled guards and needs no solver at run time. Beside it in this package:
its answers (``decision``), one decision's checks (``decide``, the common case in one
generated step: ``fast``), the halt protocol (``halt``), the reasons for a false guard
(``explain``), its construction (``build``, :meth:`Gate.from_spec`), the rule that a state
follows the last executed function (``ready``), the operator's reset and restart
(``operator``).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.audit.sinks import AuditSink
from medvla_safety.runtime.gate.build import build_gate, make_runtime, time_limits
from medvla_safety.runtime.gate.decide import decide
from medvla_safety.runtime.gate.decision import (
    Check,
    Decision,
    HaltStep,
    Reason,
    Verdict,
    make_decision,
    safe_text,
)
from medvla_safety.runtime.gate.fast import ProposalMemo
from medvla_safety.runtime.gate.halt import HaltHooks, LoggingHaltHooks, run_halt
from medvla_safety.runtime.gate.monitor import Controlled
from medvla_safety.runtime.gate.operator import operate, report_completion
from medvla_safety.runtime.gate.proposal import DEFAULT_MAX_CHARS, Proposal
from medvla_safety.runtime.gate.ready import ReadyRule, clock_reading
from medvla_safety.runtime.gate.recorded import outside, record_decision, world_moved
from medvla_safety.runtime.gate.state import TIMESTAMP
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Gate"]

log = logging.getLogger("medvla_safety.gate")

_MAX_FLOAT, _tuple = sys.float_info.max, tuple.__new__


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
        max_state_age_s, max_future_s = time_limits(spec, max_state_age_s, max_future_s)
        self.spec = spec
        self.certificate_sha256 = certificate_sha256
        self.audit = audit
        self.hooks: HaltHooks = hooks if hooks is not None else LoggingHaltHooks()
        self.clock = clock
        self._rt = make_runtime(
            spec,
            clock=clock,
            max_state_age_s=max_state_age_s,
            max_future_s=max_future_s,
            max_proposal_chars=max_proposal_chars,
        )
        self._runtime = Controlled(spec)
        # the operator action the spec declares for a reset (task.reset), applied by label
        reset = spec.task.reset
        self._reset_label: str | None = None if reset is None else spec.operator[reset].label
        self._fresh = True
        self._last_clock = -math.inf
        self._halt = spec.task.halt
        self._ref = spec.ref
        self._parsed = ProposalMemo(self._rt.functions, self._rt.max_chars)
        self._ready = ReadyRule(spec)  # the last executed function and when it ends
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
                :class:`~medvla_safety.analysis.prove.certificate.Certificate`) from
                ``medvla-safety prove SPEC --certificate FILE``.
            allow_unverified: Development opt-out: build without a certificate. Logged loudly;
                every decision records that the gate was unverified.
            reprove: Prove the spec again now (Z3; about a second for the shipped spec) and
                refuse to start unless every property and built-in check is PROVED: for users
                who trust no file. Without a certificate, the gate records the hash of the
                certificate this proof makes; with one, both must prove the spec.
            certificate_key: The user's signing key (at least 16 bytes, e.g. from
                :func:`~medvla_safety.runtime.audit.read_key`): the certificate must be signed
                with it (``medvla-safety certify CERT --sign``); an unsigned or forged one is
                refused.
            audit: An :class:`~medvla_safety.runtime.audit.AuditSink` or a path for a JSONL log.
                None means decisions are not audited (logged as a warning).
            fsync: With a path for ``audit``: fsync after every record.
            audit_key: With a path for ``audit``: the key that signs the log (at least 16
                bytes, e.g. from :func:`~medvla_safety.runtime.audit.read_key`).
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
        return build_gate(
            cls,
            spec,
            certificate,
            allow_unverified=allow_unverified,
            audit=audit,
            fsync=fsync,
            audit_key=audit_key,
            hooks=hooks,
            clock=clock,
            max_state_age_s=max_state_age_s,
            max_future_s=max_future_s,
            max_proposal_chars=max_proposal_chars,
            reprove=reprove,
            certificate_key=certificate_key,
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
        return self._valid_now(state)[1]

    def _valid_now(self, state: object) -> tuple[dict[str, Any] | None, Reason | None]:
        now, clock_problem = self._read_clock(advance=False)
        snap, problem = self._rt.validator.snapshot(state)
        if problem is None and snap is not None:
            if clock_problem is not None:
                return None, clock_problem
            problem = self._rt.validator.check(snap, now)
        if problem is None:
            return snap, None
        return None, Reason(Check.STATE, problem.code, problem.message)

    def allowed(self, state: Mapping[str, Any]) -> frozenset[str]:
        """F(s): the functions whose guards hold in ``state``.

        An invalid state, or a latched gate, allows nothing but what the gate would let
        through: nothing for an invalid state, only functions enabled in the state that the
        latch permits (E_STOP) for a latched gate.
        """
        try:
            snap = self._valid_now(state)[0]
            if snap is None or self._ready.before(snap[TIMESTAMP]) is not None:
                return frozenset()
            out = self.spec.compiled_allowed(snap)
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

        Decide, then check fresh: ``state`` is measured after the answer, ``shown`` is what the
        proposer saw (both recorded); a guard that held in ``shown`` only is ``state/world-moved``,
        which does not halt (:func:`~medvla_safety.runtime.gate.recorded.world_moved`).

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
                latched = self._latched is not None
                verdict = decide(self, state, proposal, now, clock_problem, latched)
                if shown is not None and verdict.reasons and not latched:
                    verdict = world_moved(self._rt, verdict, shown)
            except Exception as exc:
                log.exception("internal error in gate.check; rejecting")
                reason = Reason(
                    Check.INTERNAL, "exception", f"{type(exc).__name__}: {safe_text(exc)}"
                )
                verdict = Verdict(None, (reason,), None, None)
            if shown is None:
                return self._finish(seq, now, verdict, raw)
            return self._finish(seq, now, verdict, raw, (shown, latency_s))

    def evaluate(
        self,
        state: Mapping[str, Any],
        proposal: str | Proposal,
        *,
        all_reasons: bool = True,
        values: bool = True,
    ) -> Decision:
        """Judge ``proposal`` as an unlatched gate would, without side effects.

        No halt protocol, no latch, no audit record, sequence 0, and the state's controlled
        variables taken as given (no run is tracked, no assumption monitored): for fuzzing and
        what-if analysis, never for deciding what a robot executes (use :meth:`check`).
        ``all_reasons=False`` stops at the first failing guard condition (faster);
        ``values=False`` leaves the values a failing guard condition read out of its reason's
        message (the same check, code and clause; faster still, for fuzzing).
        """
        now, clock_problem = self._read_clock(advance=False)
        try:
            verdict = decide(
                self, state, proposal, now, clock_problem, False, False, all_reasons, values
            )
        except Exception as exc:  # an internal failure is a rejection
            reason = Reason(Check.INTERNAL, "exception", f"{type(exc).__name__}: {safe_text(exc)}")
            verdict = Verdict(None, (reason,), None, None)
        return make_decision(
            not verdict.reasons,
            verdict.function,
            verdict.reasons,
            0,
            self._ref,
            self.certificate_sha256,
            (),
            0.0,
            verdict.notes,
        )

    def reject(
        self,
        state: Mapping[str, Any],
        reason: Reason,
        raw: object = "",
        *,
        latency_s: float | None = None,
    ) -> Decision:
        """Record a rejection decided outside the gate (a proposer timeout, a stale answer).

        Runs the halt protocol and latches exactly as a failed check would. ``state`` is the
        state the proposer was shown; ``latency_s``, the decision latency, is recorded.
        """
        with self._lock:
            self._seq += 1
            self._fresh = False
            now, clock_problem = self._read_clock(advance=True)
            verdict = outside(self._rt, state, reason, now, clock_problem)
            latency = None if latency_s is None else (None, latency_s)
            return self._finish(self._seq, now, verdict, raw, latency)

    def _finish(
        self,
        seq: int,
        now: float,
        verdict: Verdict,
        raw: object,
        shown: tuple[Mapping[str, Any] | None, float | None] | None = None,
    ) -> Decision:
        reasons = verdict.reasons
        halt: tuple[HaltStep, ...] = ()
        interrupted: list[BaseException] = []
        halt_fn = self._halt
        if self._latched is None and (reasons or verdict.notes) and verdict.halts:
            # the latch is set before any hook runs: an interrupted hook cannot leave it clear
            self._latched = reasons or verdict.notes
            halt = run_halt(self.hooks, self._latched, interrupted)
        decision = make_decision(
            not reasons,
            verdict.function,
            reasons,
            seq,
            self._ref,
            self.certificate_sha256,
            halt,
            now,
            verdict.notes,
        )
        if self.audit is not None:
            decision = record_decision(self, decision, verdict.state, raw, interrupted, shown)
        # the gate's run follows what was executed: the allowed function, else the halt
        # function when the halt protocol ran, else nothing (the environment moved alone)
        if decision.allowed:
            assert decision.function is not None
            if decision.function == halt_fn and self._latched is None:
                self._latched = (Reason(Check.LATCHED, "halted", f"{halt_fn} was executed"),)
            self._runtime.execute(decision.function, verdict.valid)
            self._ready.executed(decision.function, now, self._last_clock)
        elif decision.halt:
            self._runtime.execute(halt_fn, verdict.valid)
            self._ready.executed(halt_fn, now, self._last_clock)
        else:
            self._runtime.stutter(verdict.valid)
        if interrupted:
            raise interrupted[0]
        return decision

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
        report_completion(self, function, at)

    def _read_clock(self, *, advance: bool) -> tuple[float, Reason | None]:
        try:
            t = self._rt.clock()
        except Exception as exc:
            return math.nan, Reason(Check.STATE, "bad-clock", f"the clock failed: {safe_text(exc)}")
        if type(t) is float and self._last_clock <= t <= _MAX_FLOAT and t >= -_MAX_FLOAT:
            if advance:  # a finite reading, not before the last one: the common case
                self._last_clock = t
            return t, None
        t, problem = clock_reading(t, self._last_clock)
        if advance and problem is None:
            self._last_clock = t
        return t, problem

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
        return operate(self, operator, reason, restart=False)

    def restart(self, *, operator: str, reason: str) -> int:
        """Start a new run: the latch cleared, the controlled variables at their initial values.

        Recorded in the audit log like :meth:`reset` (with ``restart: true``); for a new
        episode or a new patient, never to get past a rejection in the middle of a run.

        Raises:
            GateConfigError: For an empty operator or reason.
            AuditError: When the restart cannot be recorded (the gate is then unchanged).
        """
        return operate(self, operator, reason, restart=True)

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

    def stamp(self, values: Mapping[str, object], timestamp: float | None = None) -> dict[str, Any]:
        """A what-if state: ``values`` as given, measured at ``timestamp`` (default: now).

        For :meth:`evaluate` (fuzzing, replaying a case, judging a dataset row), where the
        controlled variables are part of the question; a run's state comes from
        :meth:`state_for`. ``timestamp`` defaults to the gate's clock reading.

        Example:
            >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
            >>> state = gate.stamp(gate.spec.example_state(), 12.5)
            >>> state["timestamp"], gate.stamp({})["timestamp"] > 0
            (12.5, True)
        """
        state = dict(values)
        state[TIMESTAMP] = self.clock() if timestamp is None else timestamp
        return state

    @property
    def at_start(self) -> bool:
        """True before the first decision, and after :meth:`restart`."""
        return self._fresh

    def close(self) -> None:
        """Close the audit sink."""
        if self.audit is not None:
            self.audit.close()
