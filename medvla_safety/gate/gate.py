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
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from medvla_safety.audit.log import AuditSink, JsonlAuditLog
from medvla_safety.audit.records import decision_record, reset_record
from medvla_safety.errors import AuditError, GateConfigError
from medvla_safety.gate.decision import Check, Decision, HaltStep, Reason
from medvla_safety.gate.explain import GuardExplainer
from medvla_safety.gate.halt import HaltHooks, LoggingHaltHooks, run_halt
from medvla_safety.gate.proposal import DEFAULT_MAX_CHARS, ParseFailure, Proposal, parse_proposal
from medvla_safety.gate.state import StateValidator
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
        )
        self._lock = threading.Lock()
        self._seq = audit.last_sequence if audit is not None else 0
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
        hooks: HaltHooks | None = None,
        clock: Callable[[], float] = time.time,
        max_state_age_s: float = DEFAULT_MAX_STATE_AGE_S,
        max_future_s: float = DEFAULT_MAX_FUTURE_S,
        max_proposal_chars: int = DEFAULT_MAX_CHARS,
    ) -> Gate:
        """Build a gate for ``spec``, refusing when the certificate does not prove it.

        Args:
            spec: A loaded spec, a path, a registered id, or a mapping.
            certificate: The proof certificate (path or
                :class:`~medvla_safety.prove.certificate.Certificate`) from
                ``medvla-safety prove SPEC --certificate FILE``.
            allow_unverified: Development opt-out: build without a certificate. Logged loudly;
                every decision records that the gate was unverified.
            audit: An :class:`~medvla_safety.audit.AuditSink` or a path for a JSONL log.
                None means decisions are not audited (logged as a warning).
            fsync: With a path for ``audit``: fsync after every record.
            hooks: The halt protocol's hooks (default: log only).
            clock: The clock states' timestamps are compared with.
            max_state_age_s: Older states are rejected as stale.
            max_future_s: States timestamped further ahead than this are rejected.
            max_proposal_chars: Longer proposals are rejected as oversized.

        Raises:
            SpecError: The spec is invalid.
            CertificateError: The certificate is missing, altered, for another spec, or does
                not prove every property.
            GateConfigError: No certificate and no opt-out, or bad settings.
        """
        from medvla_safety.spec.load import load_spec

        loaded = load_spec(spec)
        cert_hash: str | None = None
        if certificate is None:
            if not allow_unverified:
                raise GateConfigError(
                    f"no proof certificate for {loaded.id}: run 'medvla-safety prove SPEC "
                    "--certificate FILE' and pass certificate=FILE, or pass "
                    "allow_unverified=True for development only"
                )
            log.critical(
                "UNVERIFIED GATE: %s %s (sha256 %s) is enforced without a proof certificate; "
                "do not use this near a patient",
                loaded.id,
                loaded.version,
                loaded.sha256[:12],
            )
        else:
            from medvla_safety.prove.certificate import Certificate, check_certificate

            cert = (
                certificate
                if isinstance(certificate, Certificate)
                else Certificate.read(Path(certificate))
            )
            check_certificate(cert, loaded.ref, [p.id for p in loaded.properties])
            cert_hash = cert.content_sha256
        sink: AuditSink | None
        if audit is None:
            log.warning("gate for %s has no audit log: decisions are not recorded", loaded.id)
            sink = None
        elif isinstance(audit, str | os.PathLike):
            sink = JsonlAuditLog(audit, fsync=fsync)
        else:
            sink = audit
        for name, value in (("max_state_age_s", max_state_age_s), ("max_future_s", max_future_s)):
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise GateConfigError(f"{name} must be a finite, non-negative number")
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
        """None when ``state`` is valid now, else why not."""
        problem = self._rt.validator.validate(state, self._rt.clock())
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
            if self.validate(state) is not None:
                return frozenset()
            out = frozenset(n for n, g in self._rt.guards.items() if g(state))
            if self._latched is not None:
                out = out & {self.spec.task.halt}
            return out
        except Exception:
            log.exception("gate.allowed failed; allowing nothing")
            return frozenset()

    # ---- the decision -------------------------------------------------------------------
    def check(self, state: Mapping[str, Any], proposal: str | Proposal) -> Decision:
        """Decide whether ``proposal`` may execute in ``state``.

        Args:
            state: Every observed and controlled variable of the spec, plus ``timestamp``.
            proposal: The model's raw output, or a :class:`Proposal` (its raw text is parsed
                again; the parsed fields are never trusted).

        Returns:
            A :class:`Decision`; never raises for bad input.
        """
        with self._lock:
            self._seq += 1
            seq = self._seq
            now = self._safe_clock()
            function: str | None = None
            raw: object = proposal
            try:
                function, reasons = self._decide(state, proposal, latched=self._latched is not None)
                if isinstance(proposal, Proposal):
                    raw = proposal.raw
            except Exception as exc:
                log.exception("internal error in gate.check; rejecting")
                reasons = (Reason(Check.INTERNAL, "exception", f"{type(exc).__name__}: {exc}"),)
            return self._finish(seq, now, function, reasons, state, raw)

    def evaluate(
        self, state: Mapping[str, Any], proposal: str | Proposal, *, all_reasons: bool = True
    ) -> Decision:
        """Judge ``proposal`` as an unlatched gate would, without side effects.

        No halt protocol, no latch, no audit record, sequence 0: for fuzzing and what-if
        analysis, never for deciding what a robot executes (use :meth:`check`).
        ``all_reasons=False`` stops at the first failing guard condition (faster).
        """
        try:
            function, reasons = self._decide(
                state, proposal, latched=False, all_reasons=all_reasons
            )
        except Exception as exc:  # an internal failure is a rejection
            function = None
            reasons = (Reason(Check.INTERNAL, "exception", f"{type(exc).__name__}: {exc}"),)
        return Decision(
            allowed=not reasons,
            function=function,
            reasons=reasons,
            sequence=0,
            spec=self.spec.ref,
            certificate_sha256=self.certificate_sha256,
        )

    def reject(self, state: Mapping[str, Any], reason: Reason, raw: object = "") -> Decision:
        """Record a rejection decided outside the gate (a proposer timeout, a stale answer).

        Runs the halt protocol and latches exactly as a failed check would.
        """
        with self._lock:
            self._seq += 1
            return self._finish(self._seq, self._safe_clock(), None, (reason,), state, raw)

    def _finish(
        self,
        seq: int,
        now: float,
        function: str | None,
        reasons: tuple[Reason, ...],
        state: object,
        raw: object,
    ) -> Decision:
        allowed = not reasons
        halt: tuple[HaltStep, ...] = ()
        if not allowed and self._latched is None:
            halt = self._halt(reasons)
            self._latched = reasons
        decision = Decision(
            allowed=allowed,
            function=function,
            reasons=reasons,
            sequence=seq,
            spec=self.spec.ref,
            certificate_sha256=self.certificate_sha256,
            halt=halt,
            time=now,
        )
        return self._record(decision, state, raw)

    def _safe_clock(self) -> float:
        try:
            t = float(self._rt.clock())
            return t if math.isfinite(t) else math.nan
        except Exception:
            return math.nan

    def _decide(
        self,
        state: Mapping[str, Any],
        proposal: str | Proposal,
        *,
        latched: bool,
        all_reasons: bool = True,
    ) -> tuple[str | None, tuple[Reason, ...]]:
        rt = self._rt
        # check 1: the action space
        if isinstance(proposal, Proposal):
            parsed = parse_proposal(proposal.raw, rt.functions, max_chars=rt.max_chars)
            if isinstance(parsed, Proposal) and parsed.function != proposal.function:
                return None, (
                    Reason(
                        Check.ACTION_SPACE,
                        "inconsistent-proposal",
                        f"the proposal says {proposal.function!r} but its raw text "
                        f"names {parsed.function!r}",
                    ),
                )
        else:
            parsed = parse_proposal(proposal, rt.functions, max_chars=rt.max_chars)
        if isinstance(parsed, ParseFailure):
            return None, (Reason(Check.ACTION_SPACE, parsed.code, parsed.message),)
        function = parsed.function
        # check 2a: the state
        now = rt.clock()
        problem = rt.validator.validate(state, now)
        if problem is not None:
            return function, (Reason(Check.STATE, problem.code, problem.message),)
        # the latch: after a rejection only the halt function passes, until an operator reset
        halt = self.spec.task.halt
        if latched and function != halt:
            return function, (
                Reason(
                    Check.LATCHED,
                    "awaiting-reset",
                    f"the gate is halted after a rejection; only {halt} is "
                    "allowed until an operator reset",
                ),
            )
        # check 2b: the compiled guard
        if rt.guards[function](state):
            return function, ()
        return function, rt.explainer.reasons(function, state, all_reasons)

    def _halt(self, reasons: tuple[Reason, ...]) -> tuple[HaltStep, ...]:
        return run_halt(self.hooks, reasons)

    def _record(self, decision: Decision, state: object, raw: object) -> Decision:
        if self.audit is None:
            return decision
        record = decision_record(
            seq=decision.sequence,
            time=decision.time,
            spec=decision.spec,
            certificate=decision.certificate_sha256,
            state=state,
            proposal=raw if not isinstance(raw, str) else raw[: 4 * self._rt.max_chars],
            decision=decision.to_json(),
        )
        try:
            self.audit.append(record)
            return decision
        except Exception as exc:
            log.critical("audit write failed (%s); rejecting", exc)
            reasons = (*decision.reasons, Reason(Check.AUDIT, "write-failed", str(exc)))
            halt = decision.halt
            if self._latched is None or decision.allowed:
                halt = self._halt(reasons)
                self._latched = reasons
            return dataclasses.replace(decision, allowed=False, reasons=reasons, halt=halt)

    # ---- the operator -------------------------------------------------------------------
    def reset(self, *, operator: str, reason: str) -> int:
        """Clear the latch after a handover; recorded in the audit log.

        Args:
            operator: Who resets (a non-empty name or id).
            reason: Why (non-empty).

        Returns:
            The sequence number of the reset record.

        Raises:
            GateConfigError: For an empty operator or reason.
            AuditError: When the reset cannot be recorded (the latch then stays set).
        """
        for label, value in (("operator", operator), ("reason", reason)):
            if not isinstance(value, str) or not value.strip() or len(value) > 500:
                raise GateConfigError(f"reset needs a non-empty {label} (at most 500 characters)")
        with self._lock:
            self._seq += 1
            record = reset_record(
                seq=self._seq,
                time=self._safe_clock(),
                spec=self.spec.ref,
                operator=operator,
                reason=reason,
                cleared=[r.to_json() for r in self._latched or ()],
            )
            if self.audit is not None:
                try:
                    self.audit.append(record)
                except Exception as exc:
                    raise AuditError(f"reset not recorded, latch kept: {exc}") from None
            self._latched = None
            log.warning("gate reset by %s: %s", operator, reason)
            return self._seq

    def close(self) -> None:
        """Close the audit sink."""
        if self.audit is not None:
            self.audit.close()
