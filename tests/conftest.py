"""Shared fixtures: the shipped spec, its document, and ready-made states."""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, settings

from medvla_safety.runtime.spec import Spec, load_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC_PATH = ROOT / "specs" / "electrode_implantation.yaml"

settings.register_profile(
    "ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec(SPEC_PATH)


@pytest.fixture(scope="session")
def _spec_doc_original() -> dict[str, Any]:
    return yaml.safe_load(SPEC_PATH.read_text())


@pytest.fixture
def spec_doc(_spec_doc_original: dict[str, Any]) -> dict[str, Any]:
    """The shipped spec's document: a fresh copy per test, so tests may change it."""
    return copy.deepcopy(_spec_doc_original)


@pytest.fixture
def mutate(spec_doc: dict[str, Any]) -> Callable[[Callable[[dict[str, Any]], None]], Spec]:
    """Load a copy of the shipped spec changed by ``fn``."""

    def run(fn: Callable[[dict[str, Any]], None]) -> Spec:
        doc = copy.deepcopy(spec_doc)
        fn(doc)
        return load_spec(doc)

    return run


def ready_state(**changes: Any) -> dict[str, Any]:
    """A valid state in which every function is enabled (aligned, vision ready)."""
    state: dict[str, Any] = {
        "camera_ok": True,
        "exposure": 0.5,
        "focus": 0.8,
        "range_initialized": True,
        "err_x_um": 1.0,
        "err_y_um": -2.0,
        "estop_latched": False,
        "phase": "preparing",  # the controlled variables at their initial values: a gate's
        "inserted": False,  # first state (pass ``**gate.controlled`` for later ones)
        "rounds_used": 0,
        "timestamp": time.time(),
    }
    state.update(changes)
    return state


def triplet(function: str, think: str = "reasoning", answer: str = "judgement") -> str:
    return f"<think>{think}</think><answer>{answer}</answer><function>{function}</function>"


def tiny_spec(
    sid: str, state: dict[str, Any], functions: dict[str, Any], *, halt: str, goal: str
) -> dict[str, Any]:
    """A minimal schema-2 spec document (``sid-v1``) for tests of one behaviour."""
    return {
        "id": f"{sid}-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": halt, "goal": goal, "instructions": ["Go."]},
        "state": state,
        "functions": {
            name: {"category": "action_execution", **body} for name, body in functions.items()
        },
    }


def done(gate: Any, decision: Any) -> Any:
    """Report that what ``decision`` executed finished at once, at the decision (an instant plant).

    The gate judges a state only when it was measured after the last executed function
    finished (``Gate.completed``); a test that chains decisions on fresh states reports it.
    Returns ``decision``.
    """
    executed = (
        decision.function if decision.allowed else (gate.spec.task.halt if decision.halt else None)
    )
    if executed is not None and decision.time is not None:
        from medvla_safety.errors import AuditError

        # a broken log records no report: the gate keeps its own rule, as it should
        with contextlib.suppress(AuditError):
            gate.completed(executed, at=decision.time)
    return decision


# ---- every audit log a test writes must be a path of the proved system (issue 21) ---------


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "conform_skip(reason): the audit logs this test writes under tmp_path are not "
        "checked by medvla_safety.analysis.conform after it (a log the test doctors, or a known "
        "divergence: name it)",
    )


def _audit_logs(folder: Path) -> list[tuple[Path, str, str]]:
    """The audit logs under ``folder``: (path, spec id, spec sha256) from their first record."""
    from medvla_safety.runtime.audit.log import parse_record

    found = []
    for path in sorted(folder.rglob("*.jsonl"))[:50]:
        try:
            with path.open("rb") as fh:
                first = fh.readline(1 << 20).rstrip(b"\n")
        except OSError:
            continue
        rec = parse_record(first)
        named = rec.get("spec") if isinstance(rec, dict) else None
        if isinstance(named, dict) and isinstance(named.get("sha256"), str):
            found.append((path, str(named.get("id")), named["sha256"]))
    return found


def _trace(request: pytest.FixtureRequest, name: str, text: str) -> None:
    """With ``MEDVLA_CONFORM_TRACE=FILE``, note each log checked there (for measuring)."""
    out = os.environ.get("MEDVLA_CONFORM_TRACE")
    if out:
        with open(out, "a", encoding="utf-8") as fh:
            fh.write(f"{request.node.nodeid} {name}: {text}\n")


@pytest.fixture(autouse=True)
def _audit_logs_conform(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Any:
    """After each test, run ``conform`` on every audit log it wrote.

    The logs: every ``*.jsonl`` audit log under the test's ``tmp_path`` (when it used one),
    and every ``MemoryAuditSink`` it made. The spec of a log is one a gate of the test was
    built with, or the registered spec the log names; a log whose spec cannot be found, and one
    that does not verify (a test of the audit log's own checks), is left to the test. A
    divergence fails the test. Opt out with ``@pytest.mark.conform_skip("why")``.
    """
    if request.node.get_closest_marker("conform_skip"):
        yield
        return
    tmp: Path | None = None
    if "tmp_path" in request.fixturenames:
        tmp = request.getfixturevalue("tmp_path")
    from medvla_safety.runtime.audit import MemoryAuditSink
    from medvla_safety.runtime.gate import Gate

    specs: dict[str, Spec] = {}
    sinks: list[MemoryAuditSink] = []
    gate_init, sink_init = Gate.__init__, MemoryAuditSink.__init__

    @functools.wraps(gate_init)
    def gate_recording(self: Gate, spec: Spec, **kw: Any) -> None:
        specs[spec.sha256] = spec
        gate_init(self, spec, **kw)

    @functools.wraps(sink_init)
    def sink_recording(self: MemoryAuditSink) -> None:
        sink_init(self)
        sinks.append(self)

    monkeypatch.setattr(Gate, "__init__", gate_recording)
    monkeypatch.setattr(MemoryAuditSink, "__init__", sink_recording)
    yield
    monkeypatch.undo()
    problem = divergent_logs(
        tmp, sinks, specs, trace=lambda name, text: _trace(request, name, text)
    )
    if problem is not None:
        pytest.fail(problem, pytrace=False)


def divergent_logs(
    tmp: Path | None,
    sinks: list[Any],
    specs: dict[str, Spec],
    trace: Callable[[str, str], None] = lambda name, text: None,
) -> str | None:
    """Why the first audit log under ``tmp`` or in ``sinks`` is not a path of its spec, or None.

    ``specs`` maps spec hashes to the specs the test built gates with; a log naming another
    spec is checked against the registered spec of its id when the hashes agree, else skipped.
    A log that does not verify is skipped (left to the test).
    """
    from medvla_safety.analysis.conform import conform, conform_records
    from medvla_safety.errors import ConformError, MedVLAError

    logs: list[tuple[Any, str, str]] = [] if tmp is None else list(_audit_logs(tmp))
    for sink in sinks:
        named = sink.records[0].get("spec") if sink.records else None
        if isinstance(named, dict) and isinstance(named.get("sha256"), str):
            logs.append((sink, str(named.get("id")), named["sha256"]))
    for log, sid, sha in logs:
        spec = specs.get(sha)
        if spec is None:
            try:
                spec = load_spec(sid)
            except MedVLAError:
                continue
            if spec.sha256 != sha:
                continue
        name = log.name if isinstance(log, Path) else f"MemoryAuditSink#{sinks.index(log)}"
        started = time.perf_counter()
        try:
            if isinstance(log, Path):
                result = conform(log, spec)
            else:
                result = conform_records(log.records, spec, source=name)
        except ConformError as exc:
            trace(name, f"not checked: {exc}")
            continue  # a log that does not verify: the test's own business
        trace(
            name,
            f"{'ok' if result.ok else 'DIVERGES'} {result.records} records "
            f"{time.perf_counter() - started:.3f}s {result.divergence or ''} "
            f"{' '.join(result.unchecked)}",
        )
        if not result.ok:
            shown = log if isinstance(log, Path) else "LOG"
            return (
                f"the audit log {name} is not a path of {spec.id}: {result.divergence} "
                f"(medvla-safety conform {shown} --spec {spec.file or spec.id})"
            )
    return None


#: Per-test timeouts (pytest-timeout): every test has pyproject.toml's ``timeout`` (300 s);
#: one marked slow (training, whole pipelines, hypothesis searches over the simulator) has this.
SLOW_TIMEOUT_S = 900


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))
