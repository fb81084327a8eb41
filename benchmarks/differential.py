"""Differential campaign: prove (Z3), certify (cvc5) and the explicit-state oracle on N specs.

Run: python benchmarks/differential.py --n 10000 --seed 0 --out differential-out

Draws N random specs (``medvla_safety.analysis.testing.specs``, seeded), compares the three
witnesses
on each (``medvla_safety.analysis.testing.differential.compare``), prints specs per second and the
disagreements by kind (known ones, which an open issue explains, apart), and writes the
first disagreements of each kind, reduced to a minimal spec (every property, function,
rule, clause and effect whose removal keeps the disagreement removed), as YAML under
``--out`` with what each witness said in its header. Target: 0 disagreements.
"""

from __future__ import annotations

import argparse
import collections
import copy
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, Phase, given, seed, settings

from medvla_safety.analysis.oracle import EXTENDED_CHECKS
from medvla_safety.analysis.testing.differential import Disagreement, compare, known_bug
from medvla_safety.analysis.testing.specs import specs
from medvla_safety.errors import MedVLAError
from medvla_safety.runtime.spec import load_spec

Signature = tuple[str, str, str]


def signatures(doc: dict[str, Any], certify: bool) -> dict[Signature, Disagreement]:
    """The disagreements on ``doc``, by (kind, property kind, known issue or 'NEW')."""
    try:
        spec = load_spec(doc)
    except MedVLAError:
        return {}
    out: dict[Signature, Disagreement] = {}
    for d in compare(spec, certify_proofs=certify).disagreements:
        out.setdefault((d.kind, d.property_kind, known_bug(spec, d) or "NEW"), d)
    return out


def candidates(doc: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """Smaller documents: one part of ``doc`` removed or simplified."""

    def without(path: tuple[Any, ...]) -> dict[str, Any]:
        new = copy.deepcopy(doc)
        cur: Any = new
        for key in path[:-1]:
            cur = cur[key]
        del cur[path[-1]]
        if len(path) == 2 and isinstance(path[1], int) and not new[path[0]]:
            del new[path[0]]  # an emptied list: the key goes too
        return new

    for i in reversed(range(len(doc.get("properties", ())))):
        if len(doc["properties"]) > 1:
            yield without(("properties", i))
    for key in ("environment", "init"):
        for i in reversed(range(len(doc.get(key, ())))):
            yield without((key, i))
    if doc["task"]["goal"] != doc["task"]["halt"]:
        new = copy.deepcopy(doc)
        new["task"]["goal"] = new["task"]["halt"]
        yield new
    if "operator" in doc:
        yield without(("operator",))
    if "time" in doc:
        yield without(("time",))
    for name, f in list(doc["functions"].items()):
        if len(doc["functions"]) > 1 and name not in doc["task"].values():
            yield without(("functions", name))
        for var in list(f.get("effect", {})):
            yield without(("functions", name, "effect", var))
        req = f.get("requires")
        if isinstance(req, list):
            for i in reversed(range(len(req))):
                new = copy.deepcopy(doc)
                new["functions"][name]["requires"] = req[:i] + req[i + 1 :] or "true"
                yield new
        elif req != "true":
            new = copy.deepcopy(doc)
            new["functions"][name]["requires"] = "true"
            yield new
    for name in list(doc["state"]):
        if len(doc["state"]) > 1:
            yield without(("state", name))


def reduce(doc: dict[str, Any], keep: Callable[[dict[str, Any]], bool], budget: int) -> Any:
    """Greedy reduction: apply any candidate that keeps the disagreement, until none does."""
    tries = 0
    changed = True
    while changed and tries < budget:
        changed = False
        for cand in candidates(doc):
            tries += 1
            if keep(cand):
                doc, changed = cand, True
                break
            if tries >= budget:
                break
    return doc, tries


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=10_000, help="how many random specs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("differential-out"))
    ap.add_argument("--no-certify", action="store_true", help="skip the cvc5 re-check")
    ap.add_argument("--keep", type=int, default=2, help="reduced specs written per kind")
    ap.add_argument("--reduce-budget", type=int, default=150, help="reduction tries per spec")
    ap.add_argument("--max-seconds", type=float, default=None, help="stop drawing after this")
    args = ap.parse_args()
    certify = not args.no_certify
    counts: collections.Counter[Signature] = collections.Counter()
    first: dict[Signature, list[tuple[dict[str, Any], Disagreement]]] = {}
    stats: collections.Counter[str] = collections.Counter()
    t0 = time.perf_counter()

    @seed(args.seed)
    @settings(
        max_examples=args.n,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(specs())
    def run(doc: dict[str, Any]) -> None:
        if args.max_seconds is not None and time.perf_counter() - t0 > args.max_seconds:
            return
        stats["specs"] += 1
        try:
            spec = load_spec(doc)
        except MedVLAError:
            stats["load-errors"] += 1
            return
        got = compare(spec, certify_proofs=certify)
        stats["exact"] += got.oracle.exact
        stats["obligations"] += got.obligations
        for v in got.verdicts.values():
            stats[f"verdict:{v}"] += 1
        for o in got.outcomes.values():
            stats[f"oracle:{o}"] += 1
        for check in EXTENDED_CHECKS:  # what the runs with re-asks and resets were judged
            stats[f"{check}:{got.verdicts.get(check)}/{got.outcomes.get(check)}"] += 1
        seen = set()
        for d in got.disagreements:
            sig = (d.kind, d.property_kind, known_bug(spec, d) or "NEW")
            if sig in seen:
                continue
            seen.add(sig)
            counts[sig] += 1
            kept = first.setdefault(sig, [])
            if len(kept) < args.keep:
                kept.append((copy.deepcopy(doc), d))
        if stats["specs"] % 100 == 0:
            rate = stats["specs"] / (time.perf_counter() - t0)
            print(f"  {stats['specs']} specs, {rate:.2f}/s, {sum(counts.values())} disagreeing")

    run()
    elapsed = time.perf_counter() - t0
    n = stats["specs"]
    print(
        f"{n} specs in {elapsed:.0f} s: {n / elapsed:.2f} specs/s "
        f"({'prove + certify + oracle' if certify else 'prove + oracle'}); "
        f"{stats['exact']} decided exactly by the oracle (finite domains), "
        f"{stats['load-errors']} failed to load; {stats['obligations']} cvc5 obligations"
    )
    print("verdicts:", {k: v for k, v in sorted(stats.items()) if k.count(":") == 1})
    for check in EXTENDED_CHECKS:
        pairs = {k.split(":", 2)[2]: v for k, v in sorted(stats.items()) if k.startswith(check)}
        print(f"{check} (prover/oracle):", pairs)
    total_new = sum(c for (_, _, known), c in counts.items() if known == "NEW")
    print(f"specs with a disagreement: {sum(counts.values())} ({total_new} not explained)")
    for (kind, pkind, known), c in counts.most_common():
        print(f"  {c:5d}  {kind:18s} {pkind:15s} {known}")
    args.out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"specs": n, "seconds": elapsed, "stats": dict(stats), "kinds": []}
    for sig, cases in first.items():
        for i, (doc, d) in enumerate(cases):

            def keep(cand: dict[str, Any], sig: Signature = sig) -> bool:
                return sig in signatures(cand, certify)

            small, tries = reduce(doc, keep, args.reduce_budget)
            final = signatures(small, certify).get(sig, d)
            name = f"{sig[0]}-{sig[1]}-{'new' if sig[2] == 'NEW' else 'known'}-{i}.yaml"
            header = "\n".join(
                f"# {line}"
                for line in [
                    f"{sig[0]} on {final.property_id} ({sig[1]}): {sig[2]}",
                    f"reduced in {tries} tries",
                    "prover:",
                    *final.prover.splitlines(),
                    "oracle:",
                    *final.oracle.splitlines(),
                    "certify:",
                    *(line for c in final.certify for line in c.splitlines()),
                ]
            )
            body = yaml.safe_dump(small, sort_keys=False, default_flow_style=None, width=100)
            (args.out / name).write_text(header + "\n" + body)
            summary["kinds"].append(
                {"file": name, "count": counts[sig], **final.to_json(), "known": sig[2]}
            )
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    print(f"wrote {len(summary['kinds'])} reduced specs to {args.out}")


if __name__ == "__main__":
    main()
