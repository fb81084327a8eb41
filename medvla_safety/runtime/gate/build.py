"""Building a gate: the spec loaded, its proof checked, its limits and audit sink settled.

:meth:`Gate.from_spec <medvla_safety.runtime.gate.gate.Gate.from_spec>` runs :func:`build_gate`; the
gate's constructor takes what it settles (:func:`time_limits`, :func:`make_runtime`). Nothing
here runs on a decision.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.audit.sinks import AuditSink, JsonlAuditLog
from medvla_safety.runtime.expr.nodes import Expr, Lit
from medvla_safety.runtime.gate.explain import GuardExplainer
from medvla_safety.runtime.gate.fast import FastSnapshot, FastSteps, fast_snapshot
from medvla_safety.runtime.gate.halt import HaltHooks
from medvla_safety.runtime.gate.monitor import Monitor
from medvla_safety.runtime.gate.state import StateValidator
from medvla_safety.runtime.spec.compiled import Spec

if TYPE_CHECKING:
    from medvla_safety.runtime.gate.gate import Gate

__all__ = [
    "DEFAULT_MAX_FUTURE_S",
    "DEFAULT_MAX_STATE_AGE_S",
    "Runtime",
    "build_gate",
    "make_runtime",
    "time_limits",
]

log = logging.getLogger("medvla_safety.gate")

DEFAULT_MAX_STATE_AGE_S = 5.0
DEFAULT_MAX_FUTURE_S = 0.5

G = TypeVar("G", bound="Gate")


@dataclass
class Runtime:
    """What a decision reads, built once per gate from its spec and settings."""

    guards: dict[str, Callable[[Mapping[str, Any]], bool]]
    functions: frozenset[str]
    function_list: tuple[str, ...]
    validator: StateValidator
    fast_snapshot: FastSnapshot
    clock: Callable[[], float]
    max_chars: int
    explainer: GuardExplainer
    monitor: Monitor
    halt_always: bool
    steps: FastSteps
    plain_runs: bool  # no state rules: a run's common decision takes a fast step


def make_runtime(
    spec: Spec,
    *,
    clock: Callable[[], float],
    max_state_age_s: float,
    max_future_s: float,
    max_proposal_chars: int,
) -> Runtime:
    """The compiled guards, validator, explainer and monitor of ``spec``, built once."""
    validator = StateValidator(spec, max_age_s=max_state_age_s, max_future_s=max_future_s)
    monitor = Monitor(spec)
    return Runtime(
        guards=dict(spec.compiled_guards),
        functions=frozenset(spec.function_names),
        function_list=spec.function_names,
        validator=validator,
        fast_snapshot=fast_snapshot(validator),
        clock=clock,
        max_chars=max_proposal_chars,
        explainer=GuardExplainer(spec),  # the reasons compiled now, not on a rejection
        monitor=monitor,
        halt_always=_always_true(spec.functions[spec.task.halt].guard),
        steps=FastSteps(spec, validator, monitor),
        plain_runs=not monitor.state_rules,
    )


def time_limits(spec: Spec, max_age: object, max_future: object) -> tuple[float, float]:
    """The gate's staleness and future limits: the spec's (its time base), or stricter.

    A state older than the spec's ``max_state_age_s`` is outside what the proof covers, and a
    timestamp further ahead than its ``max_clock_skew_s`` shows clocks disagreeing by more than
    it assumes; so a laxer limit is refused. The spec's exact values are rounded down to the
    float the gate compares with.
    """
    from medvla_safety.runtime.expr.compile import float_below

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
    from medvla_safety.analysis.prove import prove
    from medvla_safety.analysis.prove.certificate import Certificate, check_certificate
    from medvla_safety.errors import CertificateError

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


def build_gate(
    cls: type[G],
    spec: Spec | str | os.PathLike[str] | Mapping[str, Any],
    certificate: str | os.PathLike[str] | Any,
    *,
    allow_unverified: bool,
    audit: AuditSink | str | os.PathLike[str] | None,
    fsync: bool,
    audit_key: bytes | None,
    hooks: HaltHooks | None,
    clock: Callable[[], float],
    max_state_age_s: float | None,
    max_future_s: float | None,
    max_proposal_chars: int,
    reprove: bool,
    certificate_key: bytes | None,
) -> G:
    """What :meth:`Gate.from_spec <medvla_safety.runtime.gate.gate.Gate.from_spec>` does."""
    from medvla_safety.runtime.spec.load import load_spec

    loaded = load_spec(spec)
    max_state_age_s, max_future_s = time_limits(loaded, max_state_age_s, max_future_s)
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
        from medvla_safety.analysis.prove.certificate import Certificate, check_certificate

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
