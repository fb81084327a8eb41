"""The report's proofs section lists every assumption each proof uses (issue 11, hole 7)."""

from __future__ import annotations

import json
from pathlib import Path

from medvla_safety.analysis.prove import prove
from medvla_safety.outputs.report import report_content
from medvla_safety.outputs.report.render import render_html
from medvla_safety.runtime.spec import load_spec
from tests.prove.test_proof_soundness import HIDDEN_DOMAIN


def test_each_proof_lists_its_assumptions(tmp_path: Path) -> None:
    spec = load_spec(HIDDEN_DOMAIN)
    report = prove(spec)
    (tmp_path / "proof.json").write_text(json.dumps(report.to_json()))
    content = report_content(tmp_path, spec=spec)
    rows = {r["id"]: r for r in content["proof"]["properties"]}
    assert rows["go-only-near"]["assumptions"] == ["assume:domain:h"]
    assert rows["once"]["assumptions"] == []
    html = render_html(content)
    assert "assumes: <code>assume:domain:h</code>" in html
