"""Certify time: cvc5 re-checks every proof of the shipped spec and of synthetic specs.

Run: python benchmarks/certify_speed.py

Target: the shipped spec is re-checked in <= 5 s. The baseline, measured in the same run, is
the Z3 proof itself (the ratio says what independent checking costs on top of proving).
"""

from __future__ import annotations

import argparse
import time

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.analysis.testing.synthetic import synthetic_spec
from medvla_safety.runtime.spec import load_spec


def row(name: str, spec_doc: object) -> None:
    spec = load_spec(spec_doc)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    report = prove(spec)
    t_prove = time.perf_counter() - t0
    cert = Certificate.from_report(report)
    t0 = time.perf_counter()
    result = certify(cert, spec)
    t_cert = time.perf_counter() - t0
    slowest = max(result.answers, key=lambda a: a.seconds)
    print(
        f"{name}: {result.summary()}, certify {t_cert:.2f} s vs prove {t_prove:.2f} s "
        f"(x{t_cert / t_prove:.2f}; slowest {slowest.obligation.id} {slowest.seconds:.3f} s)"
        + ("" if result.ok else "  NOT OK")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10, 30])
    args = ap.parse_args()
    row("electrode-implantation-v1 (target <= 5 s)", "electrode-implantation-v1")
    for n in args.sizes:
        row(f"synthetic n={n}", synthetic_spec(n))


if __name__ == "__main__":
    main()
