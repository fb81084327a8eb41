"""Assurance-case time: the GSN case of the shipped spec, from a folder of real evidence.

Run: python benchmarks/assurance_speed.py [--evidence DIR] [--repeat 5]

Without --evidence it proves the spec, writes the certificate and (when cvc5 is installed) the
cvc5 re-check into a temporary folder first. Figures: building the case (median of the runs),
writing its gsn2x YAML and drawing its SVG figures. The baseline, measured in the same run, is
the report's traceability matrix alone (the case reads the same matrix and then argues over
it), so the ratio says what the argument costs on top of the matrix.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from medvla_safety.outputs.assurance import build_case
from medvla_safety.outputs.assurance.figure import overview_svg, strategy_svg
from medvla_safety.outputs.assurance.gsn2x import dump_gsn2x
from medvla_safety.outputs.evidence.inputs import read_inputs
from medvla_safety.outputs.evidence.traceability import default_tests_dir, traceability
from medvla_safety.runtime.spec import load_spec


def median(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def make_evidence(root: Path) -> None:
    import json

    from medvla_safety.analysis.prove import prove
    from medvla_safety.analysis.prove.certificate import Certificate

    spec = load_spec("electrode-implantation-v1")
    report = prove(spec)
    (root / "proof.json").write_text(json.dumps(report.to_json()))
    cert = Certificate.from_report(report)
    cert.write(root / "certificate.json")
    try:
        from medvla_safety.analysis.certify import certify
        from medvla_safety.analysis.certify.artefact import CertifyArtefact
    except ImportError:
        return
    art = CertifyArtefact.from_result(certify(cert, spec), cert)
    (root / "certify.json").write_text(art.model_dump_json())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--evidence", type=Path)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    spec = load_spec("electrode-implantation-v1")
    folder = args.evidence
    if folder is None:
        folder = Path(tempfile.mkdtemp())
        make_evidence(folder)
    found = read_inputs(folder)
    tests = default_tests_dir()
    base: list[float] = []
    built: list[float] = []
    build_case(spec, found)  # warm: the tests' sources are read and parsed once by the OS cache
    for _ in range(args.repeat):  # interleaved, so load on a shared machine hits both alike
        base.append(
            median(
                lambda: traceability(
                    spec,
                    found.data("proof"),
                    found.data("certificate"),
                    found.data("mutation"),
                    found.data("fuzz"),
                    tests,
                ),
                1,
            )
        )
        built.append(median(lambda: build_case(spec, found), 1))
    t_base, t_case = statistics.median(base), statistics.median(built)
    t_read = median(lambda: read_inputs(folder), args.repeat)
    case = build_case(spec, found)
    t_yaml = median(lambda: dump_gsn2x(case), args.repeat)
    strategies = case.by_id[case.root].supported_by
    t_svg = median(
        lambda: [overview_svg(case), *(strategy_svg(case, s) for s in strategies)], args.repeat
    )
    print(f"evidence: {sorted(f.path for f in found.files if '/' not in f.path)}")
    print(
        f"case: {len(case.nodes)} nodes, top goal {case.status(case.root).value}, {case.counts()}"
    )
    print(f"read the evidence folder  {1000 * t_read:8.1f} ms")
    print(f"traceability (baseline)   {1000 * t_base:8.1f} ms")
    print(f"build the case            {1000 * t_case:8.1f} ms  ({t_case / t_base:.2f}x baseline)")
    print(f"gsn2x YAML                {1000 * t_yaml:8.1f} ms")
    print(f"SVG figures ({1 + len(strategies)})          {1000 * t_svg:8.1f} ms")
    total = t_read + t_case + t_yaml + t_svg
    print(f"total                     {1000 * total:8.1f} ms")


if __name__ == "__main__":
    main()
