"""Which spec mutants break a property: each one proved in full, not through the killer count.

Run: python benchmarks/mutants_breaking.py goal-reachable no-dead-function estop-always-enabled

``mutate`` credits a property with the mutants it kills in the shallow search that lists the
killers; a property it credits with none either breaks on no mutant or is refuted only by a
deeper search. This settles which: every mutant that loads is proved for the named properties
alone with the default options (k-induction, Spacer, depth 16) and the REFUTED and UNKNOWN
ones are printed. Figures: the mutants that break each property, and the seconds it took
(baseline in the same run: the original spec's proof of the same properties). ``--mutants N``
proves only the first N mutants (tiny, for CI: ``--mutants 3``).
"""

from __future__ import annotations

import argparse
import time

from medvla_safety.analysis.mutate import mutants
from medvla_safety.analysis.prove import SolverOptions, prove
from medvla_safety.errors import SpecError
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.spec.document import spec_document


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("properties", nargs="+", help="property ids")
    parser.add_argument("--spec", default="electrode-implantation-v1")
    parser.add_argument("--mutants", type=int, default=None, help="only the first N mutants")
    args = parser.parse_args()
    wanted = set(args.properties)
    spec = load_spec(args.spec)
    unknown = wanted - {p.id for p in spec.properties}
    if unknown:
        parser.error(f"{args.spec} has no property {', '.join(sorted(unknown))}")
    options = SolverOptions(bmc_depth=16)
    t0 = time.perf_counter()
    original = prove(spec, options, only=wanted)
    baseline = time.perf_counter() - t0
    bad = [r.id for r in original.results if r.id in wanted and r.verdict.value != "PROVED"]
    print(f"original: {'all PROVED' if not bad else 'NOT PROVED: ' + ', '.join(bad)}")
    breaking: dict[str, list[str]] = {p: [] for p in sorted(wanted)}
    loaded = 0
    t0 = time.perf_counter()
    for m in mutants(spec_document(spec))[: args.mutants]:
        try:
            mutant = load_spec(m.doc)
        except SpecError:
            continue
        loaded += 1
        for r in prove(mutant, options, only=wanted).results:
            if r.id in wanted and r.verdict.value != "PROVED":
                breaking[r.id].append(f"{m.id} ({r.verdict.value})")
    seconds = time.perf_counter() - t0
    for pid, found in breaking.items():
        print(f"{pid}: broken by {len(found)} of {loaded} mutants that load: {', '.join(found)}")
    print(f"{seconds:.1f} s for {loaded} mutants ({seconds / max(loaded, 1):.2f} s each); "
          f"the original's proof of the same properties {baseline:.2f} s")  # fmt: skip


if __name__ == "__main__":
    main()
