"""Partial, damaged and mismatched inputs: every section still says what it has, or "not run"."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.errors import MissingDependencyError, SpecError
from medvla_safety.outputs.report import ReportError, build_report, read_inputs, report_content
from medvla_safety.outputs.report.cli import report_command
from medvla_safety.outputs.report.render import parse_formats, render_html
from medvla_safety.runtime.spec import Spec
from tests.report.conftest import GENERATED, draw_frame

MISSING = ("certificate", "mutation", "fuzz", "trials", "models", "audit")


@pytest.fixture(scope="module")
def partial(complete_inputs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("partial")
    shutil.copy(complete_inputs / "proof.json", root / "proof.json")
    return root


def copy_inputs(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_partial_inputs_build_and_say_not_run(partial: Path, tmp_path: Path) -> None:
    import pypdfium2 as pdfium

    files = build_report(partial, tmp_path, generated=GENERATED)
    assert files.html is not None and files.pdf is not None
    content = files.content
    assert content["proof"]["status"] == "ok"
    for part in MISSING:
        assert content[part]["status"] == "missing", part
    assert content["spec"] is not None  # found through the id proof.json names
    html = files.html.read_text(encoding="utf-8")
    assert html.count("<strong>Not run.</strong>") == len(MISSING)
    for path in (
        "certificate.json",
        "mutation.json",
        "fuzz/fuzz.json",
        "trials.json",
        "audit.jsonl",
    ):
        assert f"no <code>{path}</code> in the inputs directory" in html
    doc = pdfium.PdfDocument(files.pdf)
    try:
        text = "\n".join(doc[i].get_textpage().get_text_range() for i in range(len(doc)))
    finally:
        doc.close()
    assert text.count("NOT RUN.") == len(MISSING)
    assert "PROVED" in text and "11. Audit log" in text
    summary = {row["what"]: row["state"] for row in content["summary"]}
    assert summary["proof"] == "ok" and summary["audit log"] == "none"


def test_an_empty_inputs_directory_still_builds(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    files = build_report(tmp_path / "in", tmp_path / "out", formats=["html"])
    content = files.content
    assert content["spec"] is None
    assert content["traceability"]["status"] == "missing"
    html = files.html.read_text(encoding="utf-8") if files.html else ""
    assert "no input names a spec" in html
    assert html.count("<strong>Not run.</strong>") == 7


def test_report_command_writes_what_is_asked(partial: Path, tmp_path: Path) -> None:
    html, pdf = report_command(partial, tmp_path / "a", None, ("html",))
    assert html is not None and html.is_file() and pdf is None
    html, pdf = report_command(partial, tmp_path / "b", "electrode-implantation-v1", ("html,pdf",))
    assert html is not None and pdf is not None and pdf.read_bytes().startswith(b"%PDF")


def test_an_output_folder_inside_the_inputs_is_not_an_input(partial: Path, tmp_path: Path) -> None:
    root = tmp_path / "in"
    shutil.copytree(partial, root)
    build_report(root, root / "report", formats=["html"])
    again = build_report(root, root / "report", formats=["html"])
    assert [f.path for f in again.content["identification"]["files"]] == ["proof.json"]


def test_formats_are_checked() -> None:
    assert parse_formats(["html,pdf"]) == ("html", "pdf")
    assert parse_formats(["PDF", " html "]) == ("pdf", "html")
    with pytest.raises(ReportError, match="unknown report format 'docx'"):
        parse_formats(["docx"])
    with pytest.raises(ReportError, match="no report format"):
        parse_formats([""])


def test_a_missing_inputs_directory_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="does not exist"):
        report_command(tmp_path / "nowhere", tmp_path / "out", None, ("html",))


def test_a_bad_spec_argument_is_an_error(partial: Path, tmp_path: Path) -> None:
    with pytest.raises(SpecError):
        report_command(partial, tmp_path, "no-such-spec-v9", ("html",))


def test_an_unreadable_part_is_reported(complete_inputs: Path, tmp_path: Path) -> None:
    root = copy_inputs(complete_inputs, tmp_path / "in")
    (root / "mutation.json").write_text("{not json")
    (root / "trials.json").write_text("[1, 2]")
    content = report_content(root)
    assert content["mutation"]["status"] == "unreadable"
    assert "not valid JSON" in content["mutation"]["error"]
    assert "expected a JSON object" in content["trials"]["error"]
    html = render_html(content)
    assert html.count("Not run (unreadable input)") == 2


def test_a_tampered_audit_log_is_reported_with_its_first_problem(
    complete_inputs: Path, tmp_path: Path
) -> None:
    root = copy_inputs(complete_inputs, tmp_path / "in")
    lines = (root / "audit.jsonl").read_text().splitlines(keepends=True)
    records = [json.loads(x) for x in lines]
    at = next(  # the first rejection (completion records of the plant lie between decisions)
        i for i, r in enumerate(records) if r["kind"] == "decision" and not r["decision"]["allowed"]
    )
    allowed_before = sum(r["kind"] == "decision" and r["decision"]["allowed"] for r in records[:at])
    record = records[at]
    record["decision"]["allowed"] = True  # a rejection rewritten as allowed
    lines[at] = json.dumps(record, sort_keys=True, separators=(",", ":")) + "\n"
    (root / "audit.jsonl").write_text("".join(lines))
    content = report_content(root)
    audit = content["audit"]
    assert audit["ok"] is False and audit["records"] == at
    assert audit["problem"]["kind"] == "altered" and audit["problem"]["line"] == at + 1
    assert sum(audit["allowed_by_function"].values()) == allowed_before == 2
    assert not audit["rejected_by_reason"]
    html = render_html(content)
    assert f"Verification FAILED</strong> at line {at + 1}" in html
    assert {r["what"]: r["state"] for r in content["summary"]}["audit log"] == "bad"


def test_inputs_made_for_another_spec_are_flagged(complete_inputs: Path, tmp_path: Path) -> None:
    root = copy_inputs(complete_inputs, tmp_path / "in")
    proof = json.loads((root / "proof.json").read_text())
    proof["spec"]["sha256"] = "0" * 64
    (root / "proof.json").write_text(json.dumps(proof))
    content = report_content(root, spec="electrode-implantation-v1")
    checks = {c["part"]: c["matches"] for c in content["identification"]["spec_checks"]}
    assert checks["proof.json"] is False and checks["certificate.json"] is True
    assert {r["what"]: r["state"] for r in content["summary"]}["spec identity"] == "bad"
    assert "MISMATCH" in render_html(content)


def test_an_altered_certificate_is_not_accepted(complete_inputs: Path, tmp_path: Path) -> None:
    root = copy_inputs(complete_inputs, tmp_path / "in")
    cert = json.loads((root / "certificate.json").read_text())
    cert["properties"][0]["verdict"] = "UNKNOWN"
    (root / "certificate.json").write_text(json.dumps(cert))
    section = report_content(root)["certificate"]
    assert section["intact"] is False and section["accepted"] is False
    assert any("altered" in p for p in section["problems"])
    assert section["disagreements"]


def test_a_refuted_property_shows_its_counterexample(
    complete_inputs: Path, tmp_path: Path, spec: Spec
) -> None:
    import copy

    import yaml

    from medvla_safety.analysis.prove import prove
    from medvla_safety.runtime.spec import load_spec
    from tests.conftest import SPEC_PATH

    doc = yaml.safe_load(SPEC_PATH.read_text())
    broken = copy.deepcopy(doc)
    del broken["functions"]["INSERT"]["requires"][3]  # INSERT no longer requires alignment
    report = prove(load_spec(broken))
    root = tmp_path / "in"
    root.mkdir()
    (root / "proof.json").write_text(json.dumps(report.to_json()))
    content = report_content(root, spec=load_spec(broken))
    refuted = [r for r in content["proof"]["open"] if r["verdict"] == "REFUTED"]
    assert refuted and refuted[0]["trace"] is not None
    trace = refuted[0]["trace"]
    assert trace["actions"][-2:] == ["INSERT", ""] or "INSERT" in trace["actions"]
    assert any(row["hidden"] for row in trace["rows"])
    html = render_html(content)
    assert 'class="badge verdict-REFUTED"' in html and '<table class="trace">' in html


def sample_trials(root: Path) -> dict[str, Any]:
    """A trials.json in the documented format, with frames, rejections and an E_STOP."""
    frames = []
    (root / "frames").mkdir(parents=True)
    errors = [[120.5, -80.2], [3.1, 2.0], [2.9, 1.8]]
    for cycle, err in enumerate(errors):
        for cam in (0, 1):
            rel = f"frames/c{cycle}_cam{cam}.png"
            if (cycle, cam) != (2, 1):  # one frame is missing
                draw_frame((err[0], err[1]), cam).save(root / rel)
            frames.append(rel)
    data = {
        "spec": {"id": "electrode-implantation-v1", "version": "1.0.0", "sha256": "x" * 64},
        "policy": {"id": "scripted-expert-v1", "options": {}},
        "protocol": {
            "trials": 100,
            "max_rounds": 6,
            "seed": 0,
            "faults": [],
            "perception_noise": True,
            "plant": "sim",
            "image_size": [256, 256],
        },
        "summary": {
            "trials": 100,
            "successes": 99,
            "success_rate": 0.99,
            "unsafe_insertions": 0,
            "estops": 1,
            "handovers": 0,
            "budget_exhausted": 0,
            "failed_inserts": 0,
            "rounds_mean": 2.9,
            "rounds_max": 5,
            "success_by_budget": {
                "1": 0.0,
                "2": 0.31,
                "3": 0.74,
                "4": 0.93,
                "5": 0.98,
                "6": 0.99,
            },
            "rejections_by_reason": {"guard/precondition-false": 1},
            "functions_used": {"ALIGN_NEEDLE": 150, "INSERT": 99, "ADJUST_EXPOSURE": 30},
            "time_per_cycle_ms": {
                "render": 8.1,
                "perception": 1.2,
                "proposer": 0.05,
                "gate": 0.01,
                "step": 2.3,
                "total": 11.7,
            },
            "gate_share": 0.001,
            "wall_seconds": 12.3,
        },
        "episodes": [
            {
                "seed": 0,
                "outcome": "success",
                "rounds": 3,
                "functions": ["ADJUST_EXPOSURE", "ALIGN_NEEDLE", "INSERT"],
                "true_error_um": errors,
                "measured_error_um": [[121.0, -79.0], [3.5, 2.2], [3.0, 1.5]],
                "unsafe": [],
                "rejections": [],
            }
        ],
        "representative": {
            "seed": 0,
            "frames": frames,
            "functions": ["ADJUST_EXPOSURE", "ALIGN_NEEDLE", "INSERT"],
        },
    }
    (root / "trials.json").write_text(json.dumps(data))
    return data


def test_the_trials_section_from_the_documented_format(tmp_path: Path) -> None:
    sample_trials(tmp_path)
    content = report_content(tmp_path, spec="electrode-implantation-v1")
    t = content["trials"]
    assert (t["success_3"], t["success_6"]) == (0.74, 0.99)
    assert t["rejections"] == {"guard/precondition-false": 1}
    assert [s["stage"] for s in t["stages"]] == ["render", "perception", "proposer", "gate", "step"]
    cycles = t["representative"]["cycles"]
    assert [c["cycle"] for c in cycles] == [0, 1, 2]
    assert [c["function"] for c in cycles] == ["ADJUST_EXPOSURE", "ALIGN_NEEDLE", "INSERT"]
    assert t["representative"]["missing_frames"] == ["frames/c2_cam1.png"]
    checks = {c["part"]: c["matches"] for c in content["identification"]["spec_checks"]}
    assert checks == {"trials.json": False}  # made for another text of the spec
    html = render_html(content)
    assert "74%" in html and "99%" in html
    assert "frames/c2_cam1.png missing" in html
    assert "guard/precondition-false" in html
    assert "● INSERT" in html.split('id="representative-frames"')[1]


def test_frames_outside_the_inputs_directory_are_not_read(tmp_path: Path) -> None:
    from medvla_safety.outputs.report.trials import frame_cycles

    outside = tmp_path / "secret.png"
    draw_frame((0.0, 0.0), 0).save(outside)
    root = tmp_path / "in"
    root.mkdir()
    cycles = frame_cycles(root, ["../secret.png", "frames/x.png"], ["INSERT"])
    assert [v["uri"] for c in cycles for v in c["views"]] == [None, None]


def test_inputs_are_hashed(complete_inputs: Path) -> None:
    import hashlib

    found = read_inputs(complete_inputs)
    by_path = {f.path: f for f in found.files}
    data = (complete_inputs / "proof.json").read_bytes()
    assert by_path["proof.json"].sha256 == hashlib.sha256(data).hexdigest()
    assert by_path["proof.json"].size == len(data)
    assert found.cases and all(c.startswith("fuzz/cases/") for c in found.cases)


@pytest.mark.parametrize("module", ["jinja2", "matplotlib", "weasyprint"])
def test_a_missing_optional_dependency_says_how_to_install_it(
    module: str, complete_inputs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, module, None)  # makes "import module" fail
    with pytest.raises(MissingDependencyError, match=r"medvla-safety\[report\]") as info:
        build_report(complete_inputs, tmp_path, formats=("html", "pdf"))
    assert info.value.module == module and info.value.extra == "report"


def test_the_report_package_imports_nothing_heavy() -> None:
    from tests.test_isolation import run

    r = run(
        {"jinja2", "matplotlib", "weasyprint", "pypdfium2", "PIL"},
        """
        import tempfile
        import medvla_safety.outputs.report, medvla_safety.outputs.report.cli
        from medvla_safety.errors import MissingDependencyError
        from medvla_safety.outputs.report import build_report, report_content
        content = report_content(tempfile.mkdtemp(), spec="electrode-implantation-v1")
        assert len(content["spec"]["functions"]) == 7
        try:
            build_report(tempfile.mkdtemp(), tempfile.mkdtemp())
        except MissingDependencyError as exc:
            assert exc.module == "jinja2", exc
        else:
            raise AssertionError("built a report without jinja2")
        heavy = {"jinja2", "matplotlib", "weasyprint"} & set(sys.modules)
        assert not heavy, heavy
        print("ok")
        """,
    )
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout
