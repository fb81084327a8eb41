"""How long the safety report takes: gathering the content, the HTML, and the PDF.

    python benchmarks/report_speed.py [INPUTS_DIR] [--repeat 3] [--no-pdf]

Without INPUTS_DIR it makes one in a temporary folder with the real commands (prove, the
certificate, fuzz and simulate on the kinematic fake plant, and a small audit log; no mutation
analysis, which takes ~45 s: pass a folder that has mutation.json to include it). Each figure
is the median of ``--repeat`` runs; ``--no-pdf`` leaves out the PDF (about 4x the HTML's
time). Tiny (CI): ``--repeat 1 --no-pdf``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from typer.testing import CliRunner

from medvla_safety.outputs.cli import app
from medvla_safety.outputs.report import report_content
from medvla_safety.outputs.report.render import render_html, write_pdf

ROOT = Path(__file__).resolve().parent.parent
SPEC = str(ROOT / "specs" / "electrode_implantation.yaml")
T = TypeVar("T")


def invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    if result.exit_code != 0:
        raise SystemExit(f"{' '.join(args)} failed: {result.output}")
    return result.stdout


def make_inputs(root: Path) -> None:
    from medvla_safety.runtime.gate import Gate

    (root / "proof.json").write_text(invoke("prove", SPEC, "--format", "json"))
    cert = root / "certificate.json"
    invoke("prove", SPEC, "--certificate", str(cert))
    invoke(
        *("fuzz", "--spec", SPEC, "--policy", "random", "--plant", "fake", "--budget", "2000"),
        *("--episodes", "4", "--executor", "serial", "--jobs", "1", "--out", str(root / "fuzz")),
        *("--format", "json"),
    )
    invoke(
        *("simulate", "--spec", SPEC, "--plant", "fake", "--policy", "scripted", "--trials", "100"),
        *("--certificate", str(cert), "--out", str(root / "trials.json"), "--format", "json"),
    )
    gate = Gate.from_spec(SPEC, cert, audit=root / "audit.jsonl")
    state = {**gate.spec.example_state(), "timestamp": time.time()}
    for _ in range(200):
        state["timestamp"] = time.time()
        gate.check(state, "<think>t</think><answer>a</answer><function>E_STOP</function>")
    gate.close()


def timed(fn: Callable[[], T], repeat: int = 3) -> tuple[float, T]:
    """The median time of ``repeat`` calls, and the last call's value."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "inputs", nargs="?", type=Path, help="a report inputs folder (default: made here)"
    )
    parser.add_argument("--repeat", type=int, default=3, help="runs per figure (median)")
    parser.add_argument("--no-pdf", action="store_true", help="time the content and HTML only")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        inputs = args.inputs if args.inputs is not None else Path(tmp) / "inputs"
        if args.inputs is None:
            inputs.mkdir()
            start = time.perf_counter()
            make_inputs(inputs)
            print(f"inputs made in {time.perf_counter() - start:.1f} s: {inputs}")
        t_content, _ = timed(lambda: report_content(inputs), args.repeat)
        t_html, html = timed(lambda: render_html(report_content(inputs)), args.repeat)
        figures: dict[str, object] = {
            "content (read, hash, verify, summarise)": f"{t_content:.2f} s",
            "HTML (content + plots + templates)": f"{t_html:.2f} s",
            "HTML size": f"{len(html) / 1024:.0f} KiB",
        }
        if not args.no_pdf:
            pdf = Path(tmp) / "report.pdf"
            t_pdf, pages = timed(lambda: write_pdf(html, pdf), args.repeat)
            figures["PDF (WeasyPrint, from the HTML)"] = f"{t_pdf:.2f} s"
            figures["pages"] = pages
            figures["PDF size"] = f"{pdf.stat().st_size / 1024:.0f} KiB"
        print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
