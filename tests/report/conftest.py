"""A complete inputs directory made by the real commands, and a report built from it."""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from medvla_safety.analysis.executor import SerialExecutor
from medvla_safety.analysis.mutate import run_mutation
from medvla_safety.outputs.cli import app
from medvla_safety.outputs.report import ReportFiles, build_report
from medvla_safety.runtime.audit import JsonlAuditLog
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import Spec, load_spec
from tests.conftest import SPEC_PATH, done, ready_state, triplet

GENERATED = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)

# A quick, representative slice of the spec's mutants: killed ones (one per kind of property),
# survivors and an invalid one. The whole analysis (110 mutants, ~45 s) runs in a slow test.
MUTANTS = {
    "drop-clause:INSERT.requires[3]",
    "drop-clause:ALIGN_NEEDLE.requires[1]",
    "drop-clause:ADJUST_EXPOSURE.requires[1]",
    "move-boundary:definitions.vision_ready#1",
    "flip-comparison:definitions.aligned#1",
    "shift-constant:exposure_hix0.5",
    "shift-constant:tip_diameter_umx0.5",
    "drop-conjunct:definitions.active#1",
    "flip-comparison:definitions.next_round#1",
}


def invoke(*args: str, code: int = 0) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == code, (args, result.output, result.exception)
    return result.stdout


def draw_frame(err_um: tuple[float, float], camera: int, size: int = 96) -> Any:
    """A synthetic microscope view: the electrode hole and the needle tip offset by the error."""
    import numpy as np
    from PIL import Image, ImageDraw

    rng = np.random.default_rng(camera)
    base = (110 + 20 * rng.random((size, size))).astype("uint8")
    img = Image.fromarray(base, "L").convert("RGB")
    draw = ImageDraw.Draw(img)
    c = size // 2
    draw.rectangle((c - 8, c - 13, c + 8, c + 13), outline=(30, 30, 30), width=2)
    scale = 0.12  # px per um
    off = err_um[camera] * scale
    x = max(4.0, min(size - 4.0, c + off))
    draw.line((x, 0, x, c), fill=(200, 200, 210), width=3)
    draw.ellipse((x - 3, c - 3, x + 3, c + 3), fill=(235, 235, 245))
    return img


def add_frames(root: Path) -> list[str]:
    """The fake plant renders no images: draw the representative episode's frames here."""
    trials = json.loads((root / "trials.json").read_text())
    episode = max(trials["episodes"], key=lambda e: len(e["traces"]["err_x_um"]))
    (root / "frames").mkdir(exist_ok=True)
    frames = []
    traces = episode["traces"]
    for cycle, (x, y) in enumerate(zip(traces["err_x_um"], traces["err_y_um"], strict=True)):
        for cam in (0, 1):
            rel = f"frames/c{cycle}_cam{cam}.png"
            draw_frame((x[1] or 0.0, y[1] or 0.0), cam).save(root / rel)
            frames.append(rel)
    trials["representative"].update(
        {"seed": episode["seed"], "frames": frames, "functions": episode["functions"]}
    )
    (root / "trials.json").write_text(json.dumps(trials, indent=2) + "\n")
    return frames


def write_audit_log(spec: Spec, certificate: Path, path: Path) -> None:
    """A small log from the real gate: allowed decisions, a rejection, a reset, more decisions."""
    with JsonlAuditLog(path) as log:
        gate = Gate.from_spec(spec, certificate, audit=log)
        # the gate owns the controlled variables: each state carries the gate's own
        done(gate, gate.check(ready_state(), triplet("ALIGN_NEEDLE")))
        done(gate, gate.check(ready_state(**gate.controlled), triplet("ADJUST_FOCUS")))
        done(
            gate, gate.check(ready_state(**gate.controlled, camera_ok=False), triplet("INSERT"))
        )  # halt
        done(
            gate, gate.check(ready_state(**gate.controlled, estop_latched=True), triplet("E_STOP"))
        )
        gate.reset(operator="dr. grey", reason="camera restarted and checked")
        done(
            gate,
            gate.check(
                ready_state(**gate.controlled, err_x_um=1.0, err_y_um=1.0), triplet("INSERT")
            ),
        )
        done(
            gate, gate.check(ready_state(**gate.controlled), "<function>NOT_A_FUNCTION</function>")
        )


def make_inputs(root: Path) -> Path:
    """Everything the report reads, made by the real commands (mutation restricted)."""
    root.mkdir(parents=True, exist_ok=True)
    spec = load_spec(SPEC_PATH)
    (root / "proof.json").write_text(invoke("prove", str(SPEC_PATH), "--format", "json"))
    cert = root / "certificate.json"
    invoke("prove", str(SPEC_PATH), "--certificate", str(cert))
    doc = yaml.safe_load(SPEC_PATH.read_text())
    mutation = run_mutation(doc, executor=SerialExecutor(), only=lambda m: m.id in MUTANTS)
    (root / "mutation.json").write_text(json.dumps(mutation.to_json(), indent=2) + "\n")
    invoke(
        *("fuzz", "--spec", str(SPEC_PATH), "--policy", "random", "--plant", "fake"),
        *("--budget", "500", "--episodes", "2", "--executor", "serial", "--jobs", "1"),
        *("--out", str(root / "fuzz"), "--format", "json"),
    )
    invoke(
        *("simulate", "--spec", str(SPEC_PATH), "--plant", "fake", "--trials", "12"),
        *("--policy", "scripted"),
        *("--certificate", str(cert), "--out", str(root / "trials.json"), "--format", "json"),
    )
    add_frames(root)
    write_audit_log(spec, cert, root / "audit.jsonl")
    return root


@pytest.fixture(scope="session")
def complete_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_inputs(tmp_path_factory.mktemp("inputs"))


@pytest.fixture(scope="session")
def built(complete_inputs: Path, tmp_path_factory: pytest.TempPathFactory) -> ReportFiles:
    out = tmp_path_factory.mktemp("report")
    return build_report(complete_inputs, out, formats=("html", "pdf"), generated=GENERATED)


@pytest.fixture(scope="session")
def html(built: ReportFiles) -> str:
    assert built.html is not None
    return built.html.read_text(encoding="utf-8")


@pytest.fixture(scope="session")
def pdf_pages(built: ReportFiles) -> Iterator[list[str]]:
    """The text of every page of the PDF."""
    import pypdfium2 as pdfium

    assert built.pdf is not None
    doc = pdfium.PdfDocument(built.pdf)
    try:
        yield [doc[i].get_textpage().get_text_range() for i in range(len(doc))]
    finally:
        doc.close()
