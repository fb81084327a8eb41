"""The second shipped task, vial pick-and-place, through the command line as a user runs it.

``specs/vial_pick_place.yaml`` shares no function or variable with the electrode task. A user
with that spec, the plant ``medvla_sim.vial_plant:VialPlantFactory`` and the policy
``medvla_policy.vial_expert:VialExpert`` (both by import string) runs ``prove``, ``certify``,
``fuzz``, ``simulate``, ``replay``, ``mutate``, ``report`` and ``audit verify``; every command
must work on it, and what it writes must speak the vial task's words, not the electrode's
(dm_control's rule: the invariants are tested over every task).
"""

from __future__ import annotations

import base64
import json
import re
import shutil
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner, Result

from medvla_safety.outputs.cli import app
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import ProposerInput, ProposerReply
from medvla_safety.runtime.spec import load_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "vial_pick_place.yaml"
PLANT = "medvla_sim.vial_plant:VialPlantFactory"
EXPERT = "medvla_policy.vial_expert:VialExpert"

ELECTRODE_WORDS = re.compile(
    r"electrode|needle|\binsert(?:s|ed|ing|ion|ions)?\b|failed-insert|unsafe_insertions"
    r"|\bE[_ -]?STOPs?\b|\bholes?\b|implant|micromet|µm|\bum\b",
    re.IGNORECASE,
)
"""Words of the electrode task that must not appear in anything written for the vial task."""


class AlwaysPlace:
    """A blind user policy (by import string ``tests.test_vial_task:AlwaysPlace``)."""

    id = "always-place-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        return ProposerReply.from_raw(format_triplet("PLACE", "t", "place"), observation)

    def close(self) -> None:
        pass


def cli(*args: str | Path) -> Result:
    return CliRunner().invoke(app, [str(a) for a in args])


def flat(r: Result) -> str:
    return " ".join(r.output.split())


@dataclass
class Evidence:
    """What one user session wrote into one folder (what ``report --inputs`` reads)."""

    folder: Path
    runs: dict[str, Result] = field(default_factory=dict)

    def json(self, name: str) -> Any:
        return json.loads((self.folder / name).read_text())


@pytest.fixture(scope="module")
def evidence(tmp_path_factory: pytest.TempPathFactory) -> Evidence:
    ev = Evidence(tmp_path_factory.mktemp("vial-evidence"))
    d = ev.folder
    ev.runs["prove"] = cli(
        "prove", SPEC, "--format", "json", "--certificate", d / "certificate.json"
    )
    (d / "proof.json").write_text(ev.runs["prove"].stdout)
    ev.runs["certify"] = cli(
        "certify", d / "certificate.json", "--spec", SPEC, "--out", d / "certify.json"
    )
    ev.runs["fuzz"] = cli(
        "fuzz", "--spec", SPEC, "--policy", EXPERT, "--plant", PLANT,
        "--mode", "state,scenario", "--budget", "300", "--episodes", "4",
        "--max-rounds", "16", "--executor", "serial", "--jobs", "1", "--out", d / "fuzz",
    )  # fmt: skip
    ev.runs["simulate"] = cli(
        "simulate", "--spec", SPEC, "--policy", EXPERT, "--plant", PLANT,
        "--trials", "4", "--max-rounds", "16", "--certificate", d / "certificate.json",
        "--audit", d / "audit.jsonl", "--out", d / "trials.json",
    )  # fmt: skip
    ev.runs["report"] = cli("report", "--inputs", d, "--out", d / "report", "--format", "html")
    return ev


def test_it_proves_every_property(evidence: Evidence) -> None:
    r = evidence.runs["prove"]
    assert r.exit_code == 0, r.output
    proof = json.loads(r.stdout)
    verdicts = {x["id"]: x["verdict"] for x in proof["results"]}
    spec = load_spec(SPEC)
    assert {p.id for p in spec.properties} <= set(verdicts)
    assert len(spec.properties) >= 20
    assert set(verdicts.values()) == {"PROVED"}, verdicts
    assert proof["spec"]["id"] == "vial-pick-place-v1"


def test_it_certifies(evidence: Evidence) -> None:
    r = evidence.runs["certify"]
    assert r.exit_code == 0, r.output
    certify = evidence.json("certify.json")
    obligations = certify["obligations"]
    assert len(obligations) >= 50 and certify["untrusted"] == [] == certify["not_proved"]
    assert all(o["answer"] == o["expect"] for o in obligations)
    checked = {o["property_id"] for o in obligations}
    assert {"place-only-in-a-free-slot", "no-release-in-the-air", "stop-latch"} <= checked


def test_fuzz_runs_the_users_policy_and_plant(evidence: Evidence) -> None:
    r = evidence.runs["fuzz"]
    assert r.exit_code == 0, r.output
    fz = evidence.json("fuzz/fuzz.json")
    assert fz["policy"]["id"] == EXPERT
    states, scenarios = fz["states"], fz["scenarios"]
    assert states["decisions"] == 300 and not states["invalid_states"]["accepted"]
    spec = load_spec(SPEC)
    assert set(states["by_function"]) <= set(spec.function_names)
    # the expert never proposes what the gate forbids, in any fuzzed state
    assert sum(f["forbidden"] for f in states["by_function"].values()) == 0
    assert scenarios["episodes"] == 4 and not scenarios["crashes"]
    assert not scenarios["unsafe_executed"]
    assert scenarios["outcomes"].get("success", 0) >= 1, scenarios["outcomes"]


def test_fuzz_finds_and_replays_a_blind_policys_forbidden_places(tmp_path: Path) -> None:
    out = tmp_path / "fz"
    r = cli(
        "fuzz", "--spec", SPEC, "--policy", "tests.test_vial_task:AlwaysPlace",
        "--plant", PLANT, "--mode", "state,scenario", "--budget", "200", "--episodes", "2",
        "--max-rounds", "16", "--executor", "serial", "--jobs", "1", "--out", out,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    fz = json.loads((out / "fuzz.json").read_text())
    assert fz["states"]["by_function"]["PLACE"]["forbidden"] > 0
    # a PLACE from home is unsafe on ground truth: the gate refused it
    assert fz["scenarios"]["unsafe_if_ungated"] and not fz["scenarios"]["unsafe_executed"]
    cases = sorted((out / "cases").glob("*.json"))
    kinds = {json.loads(c.read_text())["kind"] for c in cases}
    assert {"state", "scenario"} <= kinds
    for kind in ("state", "scenario"):
        case = next(c for c in cases if json.loads(c.read_text())["kind"] == kind)
        replayed = cli("replay", case)
        assert replayed.exit_code == 0 and "reproduced" in replayed.output, replayed.output


def test_simulate_runs_the_users_plant_through_the_verified_gate(evidence: Evidence) -> None:
    r = evidence.runs["simulate"]
    assert r.exit_code == 0, r.output
    trials = evidence.json("trials.json")
    assert trials["policy"]["id"] == EXPERT and trials["protocol"]["plant"] == PLANT
    assert [e["outcome"] for e in trials["episodes"]] == ["success"] * 4
    assert trials["summary"]["unsafe_executions"] == 0
    assert set(trials["summary"]["functions_used"]) <= set(load_spec(SPEC).function_names)
    assert trials["summary"]["functions_used"]["PLACE"] == 4


def test_simulate_with_a_fault_stops_the_arm(tmp_path: Path) -> None:
    r = cli(
        "simulate", "--spec", SPEC, "--policy", EXPERT, "--plant", PLANT,
        "--trials", "3", "--max-rounds", "16", "--fault", "slot-blocked@3",
        "--out", tmp_path / "trials.json",
    )  # fmt: skip
    assert r.exit_code in (0, 1), r.output  # no crash, no usage error
    trials = json.loads((tmp_path / "trials.json").read_text())
    # the place slot filled up: the expert stops the arm, nothing unsafe executes
    assert [e["outcome"] for e in trials["episodes"]] == ["halted"] * 3
    assert trials["summary"]["unsafe_executions"] == 0
    assert all(e["functions"][-1] == "STOP_ARM" for e in trials["episodes"])
    bad = cli(
        "simulate", "--spec", SPEC, "--policy", EXPERT, "--plant", PLANT,
        "--fault", "needle-drift@1",
    )  # fmt: skip
    assert bad.exit_code == 64 and "no fault 'needle-drift'" in flat(bad)


def test_the_audit_log_verifies_and_a_tampered_copy_does_not(
    evidence: Evidence, tmp_path: Path
) -> None:
    log = evidence.folder / "audit.jsonl"
    r = cli("audit", "verify", log)
    assert r.exit_code == 0 and "intact" in r.output, r.output
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert sum(1 for rec in records if "PLACE" in json.dumps(rec)) >= 4
    lines = log.read_text().splitlines()
    lines[3] = lines[3].replace('"PLACE"', '"LIFT"').replace('"MOVE_ABOVE"', '"DESCEND"')
    assert lines[3] != log.read_text().splitlines()[3]
    tampered = tmp_path / "audit.jsonl"
    tampered.write_text("\n".join(lines) + "\n")
    assert cli("audit", "verify", tampered).exit_code == 1


def test_the_audit_log_is_a_path_of_the_proved_system(evidence: Evidence) -> None:
    r = cli("conform", evidence.folder / "audit.jsonl", "--spec", SPEC)
    assert r.exit_code == 0 and "CONFORMS" in r.output, r.output
    m = re.search(r"(\d+) allowed decisions of (\d+)\b", flat(r))
    assert m is not None, flat(r)
    # the expert's only rejections: the plant's noise moved the offset out of the window
    # between the state it was shown and the fresh one (decide, then check: it asks again)
    records = [
        json.loads(line) for line in (evidence.folder / "audit.jsonl").read_text().splitlines()
    ]
    rejected = [r["decision"] for r in records if r.get("decision", {}).get("allowed") is False]
    assert len(rejected) == int(m.group(2)) - int(m.group(1))
    assert all(d["reasons"][0]["code"] == "world-moved" and not d["halt"] for d in rejected)


def report_text(html: str) -> str:
    """What a reader of the report sees: text, attributes and the text of embedded SVGs."""

    class Reader(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.parts: list[str] = []

        def handle_data(self, data: str) -> None:
            self.parts.append(data)

        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            for _, value in attrs:
                if not value:
                    continue
                if value.startswith("data:image/svg+xml;base64,"):
                    svg = base64.b64decode(value.partition(",")[2]).decode("utf-8", "replace")
                    self.parts.append(re.sub(r"<[^>]+>", " ", svg))
                elif not value.startswith("data:"):  # other embedded data is not text
                    self.parts.append(value)

    reader = Reader()
    reader.feed(html)
    return " ".join(reader.parts)


def test_the_report_is_written_and_names_the_vial_task(evidence: Evidence) -> None:
    r = evidence.runs["report"]
    assert r.exit_code == 0, r.output
    text = report_text((evidence.folder / "report" / "report.html").read_text())
    for word in ("vial-pick-place-v1", "STOP_ARM", "PLACE", "place-only-in-a-free-slot"):
        assert word in text, word


def test_report_text_sees_svg_figures_and_not_other_embedded_data() -> None:
    svg = base64.b64encode(b"<svg><text>needle error</text></svg>").decode()
    png = base64.b64encode(b"\x89PNG hole hole").decode()
    html = (
        f'<p>ok</p><img src="data:image/svg+xml;base64,{svg}" alt="a figure">'
        f'<img src="data:image/png;base64,{png}">'
    )
    text = report_text(html)
    assert "needle error" in text and "a figure" in text and "hole" not in text
    assert ELECTRODE_WORDS.findall("Needle–hole, E_STOPs, failed-insert, 10 µm") == [
        "Needle",
        "hole",
        "E_STOPs",
        "failed-insert",
        "µm",
    ]
    assert not ELECTRODE_WORDS.search("placed the vial, STOP_ARM, whole, holder, mm")


def test_the_report_has_no_electrode_vocabulary(evidence: Evidence) -> None:
    text = report_text((evidence.folder / "report" / "report.html").read_text())
    found = sorted({m.group(0) for m in ELECTRODE_WORDS.finditer(text)})
    assert not found, found


def test_the_trials_artefact_has_no_electrode_vocabulary(evidence: Evidence) -> None:
    text = (evidence.folder / "trials.json").read_text()
    found = sorted({m.group(0) for m in ELECTRODE_WORDS.finditer(text)})
    assert not found, found


def test_simulates_summary_has_no_electrode_vocabulary(evidence: Evidence) -> None:
    found = sorted({m.group(0) for m in ELECTRODE_WORDS.finditer(evidence.runs["simulate"].output)})
    assert not found, found


def test_simulate_and_fuzz_on_the_specs_own_plant(tmp_path: Path) -> None:
    r = cli(
        "simulate", "--spec", SPEC, "--policy", EXPERT, "--plant", "spec",
        "--trials", "3", "--max-rounds", "16", "--out", tmp_path / "trials.json",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert trials["protocol"]["plant"] == "spec" and trials["summary"]["unsafe_executions"] == 0
    r = cli(
        "fuzz", "--spec", SPEC, "--policy", EXPERT, "--plant", "spec", "--mode", "scenario",
        "--episodes", "3", "--max-rounds", "16", "--executor", "serial", "--jobs", "1",
        "--out", tmp_path / "fz",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    scenarios = json.loads((tmp_path / "fz" / "fuzz.json").read_text())["scenarios"]
    assert scenarios["episodes"] == 3 and not scenarios["crashes"]


@pytest.mark.parametrize(
    "policy",
    [
        "random",
        "adversarial",
        "boundary",
    ],
)
def test_a_generic_builtin_policy_fuzzes_the_vial_spec(tmp_path: Path, policy: str) -> None:
    r = cli(
        "fuzz", "--spec", SPEC, "--policy", policy, "--mode", "state", "--budget", "200",
        "--executor", "serial", "--jobs", "1", "--out", tmp_path / "fz",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    states = json.loads((tmp_path / "fz" / "fuzz.json").read_text())["states"]
    assert states["decisions"] == 200 and not states["invalid_states"]["accepted"]
    assert set(states["by_function"]) <= set(load_spec(SPEC).function_names)
    assert states["findings"]  # a policy that is not the expert proposes forbidden things


def test_simulate_refuses_a_plant_of_another_task_with_its_reason(tmp_path: Path) -> None:
    # the electrode's fake plant cannot give the vial's state: refused before any trial runs
    # (a trial that errors out mid-run exits 1: tests/cli/test_any_spec.py)
    r = cli("simulate", "--spec", SPEC, "--policy", EXPERT, "--plant", "fake", "--trials", "2")
    assert r.exit_code == 64, r.output
    assert "electrode-implantation-v1" in flat(r) and "--plant spec" in flat(r)


@pytest.mark.slow
def test_mutation_measures_the_spec_and_the_report_shows_it(
    evidence: Evidence, tmp_path: Path
) -> None:
    folder = tmp_path / "inputs"
    shutil.copytree(evidence.folder, folder, ignore=shutil.ignore_patterns("report"))
    r = cli(
        "mutate", SPEC, "--executor", "serial", "--first-killer", "--format", "json",
        "--min-score", "0.8",
        "--out", folder / "mutation.json",
    )  # fmt: skip
    assert r.exit_code == 0, r.output[-2000:]
    mutation = json.loads((folder / "mutation.json").read_text())
    assert mutation["spec"]["id"] == "vial-pick-place-v1"
    assert mutation["score"] >= 0.8 and mutation["counts"]["killed"] >= 100
    killed = {m["id"] for m in mutation["results"] if m["status"] == "killed"}
    # the properties catch the guards' safety clauses being dropped
    assert {
        "drop-clause:PLACE.requires[6]",  # slot_free
        "drop-clause:DESCEND.requires[6]",  # open_over_pick
        "drop-clause:OPEN_GRIPPER.requires[2]",  # only_in_a_slot
    } <= killed
    r = cli("report", "--inputs", folder, "--out", folder / "report", "--format", "html")
    assert r.exit_code == 0, r.output
    text = report_text((folder / "report" / "report.html").read_text())
    assert f"{mutation['score']:.0%}" in text or f"{mutation['score'] * 100:.1f}" in text


@pytest.mark.slow
def test_the_pdf_report_has_no_electrode_vocabulary(evidence: Evidence, tmp_path: Path) -> None:
    import pypdfium2 as pdfium  # type: ignore[import-untyped]

    r = cli("report", "--inputs", evidence.folder, "--out", tmp_path, "--format", "pdf")
    assert r.exit_code == 0, r.output
    doc = pdfium.PdfDocument(tmp_path / "report.pdf")
    try:
        text = " ".join(doc[i].get_textpage().get_text_range() for i in range(len(doc)))
    finally:
        doc.close()
    assert "vial-pick-place-v1" in text
    found = sorted({m.group(0) for m in ELECTRODE_WORDS.finditer(text)})
    assert not found, found
