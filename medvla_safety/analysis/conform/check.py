"""Checking an audit log against the proved transition system (TLA+-style trace validation).

The log is read record by record while a model of the run is kept: the controlled variables
the spec's effects give (or the set a nondeterministic effect allows), the state the last
executed action left (``mid``, for the environment's transition rules), the latch, and the
last allowed function with its decision time (for the time rules). Every decision the gate
*allowed* must be a step of the spec; a rejection is always within the spec (failing closed),
but must run the halt protocol. Expressions are evaluated with
:func:`medvla_safety.runtime.expr.reference.evaluate` (exact rationals), sharing no code with the
gate's compiled guards or its run monitor, so this is a second witness of the gate.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from medvla_safety.analysis.conform._model import Diverged, StepChecker, declared_reset
from medvla_safety.analysis.conform._walk import LogWalk, read_log, verified
from medvla_safety.analysis.conform.results import ConformResult, Divergence
from medvla_safety.errors import ConformError
from medvla_safety.runtime.audit.log import canonical
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["ConformResult", "Divergence", "conform", "conform_records", "declared_reset"]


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
        >>> from medvla_safety.runtime.gate import Gate
        >>> log = pathlib.Path(tempfile.mkdtemp()) / "audit.jsonl"
        >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True, audit=log)
        >>> state = gate.state_for(gate.spec.example_state(), time.time())
        >>> _ = gate.check(state, "<think>t</think><answer>a</answer><function>E_STOP</function>")
        >>> gate.close()
        >>> conform(log, gate.spec).ok
        True
    """
    from medvla_safety.runtime.spec.load import load_spec

    loaded = load_spec(spec)
    path = Path(log_path)
    return _conform(read_log(path), loaded, str(path))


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
    verified(lines, source)
    return _conform([dict(r) for r in records], spec, source)


@functools.lru_cache(maxsize=16)
def _checker(spec: Spec) -> StepChecker:
    return StepChecker(spec)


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
    walk = LogWalk(_checker(loaded))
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
        except Diverged as d:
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
