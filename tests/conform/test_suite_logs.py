"""The suite's own check: every audit log a test writes is run through conform after it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.runtime.audit import MemoryAuditSink
from medvla_safety.runtime.spec import Spec
from tests.conform.test_conform import doctor, honest_run
from tests.conftest import divergent_logs

pytestmark = pytest.mark.conform_skip("the logs here are doctored on purpose")


def test_a_divergent_log_under_tmp_path_fails_the_test(spec: Spec, tmp_path: Path) -> None:
    path = tmp_path / "run" / "audit.jsonl"
    path.parent.mkdir()
    records = honest_run(spec, path)
    assert divergent_logs(tmp_path, [], {spec.sha256: spec}) is None
    doctor((path, records), 7, state__err_x_um=9.0)
    problem = divergent_logs(tmp_path, [], {})  # the registered spec of the log's id
    assert problem is not None
    assert "line 7 (seq 7): guard" in problem and f"conform {path}" in problem


def test_logs_that_do_not_verify_or_name_an_unknown_spec_are_left_alone(
    spec: Spec, tmp_path: Path
) -> None:
    path = tmp_path / "audit.jsonl"
    honest_run(spec, path)
    text = path.read_text().replace('"err_x_um":20.0', '"err_x_um":2.0', 1)
    path.write_text(text)  # altered, not re-chained: audit verify's business
    (tmp_path / "data.jsonl").write_text(json.dumps({"prompt": "x"}) + "\n")
    assert divergent_logs(tmp_path, [], {}) is None
    other = tmp_path / "other.jsonl"
    records = [json.loads(x) for x in path.read_text().splitlines()]
    for r in records:
        if "spec" in r:
            r["spec"] = {**r["spec"], "id": "unknown-v1", "sha256": "0" * 64}
    from tests.conform.test_conform import rechain

    path.unlink()
    rechain(records, other)
    assert divergent_logs(tmp_path, [], {}) is None


def test_a_divergent_memory_sink_fails_the_test(spec: Spec, tmp_path: Path) -> None:
    path = tmp_path / "a.jsonl"
    records = honest_run(spec, path)
    path.unlink()
    sink = MemoryAuditSink()
    for rec in records[:7]:
        body: dict[str, Any] = {k: v for k, v in rec.items() if k not in ("hash", "prev")}
        if body.get("seq") == 7:
            body["state"] = {**body["state"], "rounds_used": 4}
        sink.append(body)
    problem = divergent_logs(None, [sink], {spec.sha256: spec})
    assert problem is not None and "MemoryAuditSink#0" in problem and "effect" in problem
