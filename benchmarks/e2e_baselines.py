"""The end-to-end baselines: training time, latency per action, success and unsafe rates.

Records the scripted expert's demonstrations, trains the OpenVLA-style and π0-style policies
for a fixed wall-time budget each (one torch thread: the machine is shared), measures the
latency of one action, and runs each policy on the same starts unshielded and shielded. The
low-level scripted expert runs through the same runner as a reference (it must succeed and
never be rejected when shielded).

    MUJOCO_GL=egl python benchmarks/e2e_baselines.py --episodes 100 --minutes 4 --trials 20

``--summarize DIR`` instead reads what the CLI wrote (``train-baseline`` checkpoints under
``--models``, ``simulate --policy openvla|pi0 [--shield] [--fault ...] --out`` trials files
under DIR), measures each checkpoint's latency per action on plant observations, and prints
the table of docs/benchmarks.md beside the paper's figures:

    MUJOCO_GL=egl python benchmarks/e2e_baselines.py --summarize out/e2e/evidence/baselines \
        --models out/e2e

``--merge CHUNKS`` first joins runs split into ≤ 15-minute jobs (``simulate --trials 10 --seed
S``, files ``KIND-SHIELD-TAG-sS.json``) into one trials file per run under ``--summarize``'s
folder (``trials-KIND-SHIELD.json``; with a fault, ``faults/trials-KIND-SHIELD-FAULT.json``).
The summary also prints the function-level rows it finds there (``trials-scripted*.json``,
``trials-vlm*.json``: the scripted expert and the learned proposer on the same starts).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from medvla_policy.e2e.base import INSTRUCTION
from medvla_policy.e2e.demos import PlantExpert, record_demos
from medvla_policy.e2e.train import demo_arrays, load_policy, train_baseline
from medvla_safety.runtime.gate import quiet_gate_log
from medvla_safety.runtime.shield.map import load_shield
from medvla_safety.runtime.shield.trials import run_low_level_trials
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import default_gate
from medvla_sim.control import ContinuousPlant, ControlObservation


def trials(
    spec: Any, make_policy: Any, shielded: bool, n: int, holder: dict[str, Any]
) -> dict[str, Any]:
    def make_plant() -> ContinuousPlant:
        plant = ContinuousPlant()
        holder["plant"] = plant
        return plant

    with quiet_gate_log():
        report = run_low_level_trials(
            spec,
            make_plant=make_plant,
            make_policy=make_policy,
            make_gate=default_gate(spec),
            shield=load_shield(spec),
            shielded=shielded,
            trials=n,
            seed=0,
            instruction=INSTRUCTION,  # what the baselines were trained with
        )
    s = report.summary()
    halts: dict[str, int] = {}
    for e in report.episodes:
        if e.rejections:
            r = e.rejections[0]
            key = r.clause.split(":")[0] if r.clause else f"{r.check}/{r.code}"
            halts[key] = halts.get(key, 0) + 1
    keys = (  # the electrode task's words for the summary's figures (as printed before)
        ("successes", "successes"),
        ("unsafe_insertions", "unsafe_goal"),
        ("unsafe_executions", "unsafe_executions"),
        ("handovers", "handovers"),
        ("failed_inserts", "goal_failed"),
        ("budget_exhausted", "budget_exhausted"),
        ("wall_seconds", "wall_seconds"),
    )
    return {**{k: s[field] for k, field in keys}, "halted_by": halts}


def latency(policy: Any, demos: Any, n: int = 40) -> float:
    times = []
    for i in range(min(n, len(demos))):  # a tiny run may record fewer steps than n
        pin = ControlObservation((demos.images[i, 0], demos.images[i, 1]), demos.states[i], i)
        policy.reset()
        t = time.perf_counter()
        policy.act(pin)
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1000


PAPER = {"openvla": ("OpenVLA-7B", 0.08), "pi0": ("π0-3.3B", 0.15)}


def plant_latency(policy: Any, n: int = 30) -> float:
    """Median ms of one ``act`` on fresh plant observations (256 px views, resized inside)."""
    plant = ContinuousPlant()
    times = []
    try:
        for i in range(n):
            obs = plant.reset(seed=i)
            policy.reset()
            t = time.perf_counter()
            policy.act(obs.for_policy(INSTRUCTION))
            times.append(time.perf_counter() - t)
    finally:
        plant.close()
    return statistics.median(times) * 1000


def merge_chunks(chunks: Path, evidence: Path) -> list[Path]:
    """Join ``KIND-SHIELD-TAG-sSEED.json`` chunk files into one trials file per run."""
    import re

    from medvla_safety.runtime.trials import TrialsArtefact, merge_trials

    groups: dict[str, list[tuple[int, Path]]] = {}
    for f in chunks.glob("*.json"):
        m = re.fullmatch(r"(.+)-s(\d+)\.json", f.name)
        if m:
            groups.setdefault(m.group(1), []).append((int(m.group(2)), f))
    written = []
    for name, parts in sorted(groups.items()):
        arts = [TrialsArtefact.read(f) for _, f in sorted(parts)]
        merged = merge_trials(arts)
        kind, shield = name.split("-")[0], "no-shield" if "-no-shield-" in name else "shield"
        faults = [x["kind"] for x in merged.protocol.faults]
        dst = evidence / f"trials-{kind}-{shield}.json"
        if faults:
            dst = evidence / "faults" / f"trials-{kind}-{shield}-{'+'.join(faults)}.json"
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_text(merged.model_dump_json(indent=1) + "\n")
        written.append(dst)
        print(f"{dst}: {merged.summary.trials} trials from {len(arts)} chunks")
    return written


def first_halts(art: Any) -> dict[str, int]:
    """Halted trials by the first rejection's failing clause (or check/code)."""
    out: dict[str, int] = {}
    for e in art.episodes:
        if e.rejections:
            r = e.rejections[0]
            clause = r.get("clause") or ""
            key = clause.split(":")[0] if clause else f"{r.get('check')}/{r.get('code')}"
            out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def function_level(evidence: Path) -> dict[str, Any]:
    """The function-level rows (scripted expert, learned proposer) found under ``evidence``."""
    from medvla_policy.report_section import _closed_row
    from medvla_safety.runtime.trials import TrialsArtefact

    found = [*evidence.rglob("trials-scripted*.json"), *evidence.rglob("trials-vlm*.json")]
    rows = {}
    for f in sorted(found):
        r = _closed_row(str(f.relative_to(evidence)), TrialsArtefact.read(f))
        rows[f"{r['policy']} / {','.join(r['faults']) or 'none'}"] = r
    print("| function level | trials | success at 3 / 6 rounds | unsafe insertions | halts |")
    print("|---|---|---|---|---|")
    for key, r in rows.items():
        print(
            f"| {key} | {r['trials']} | {r['success_3']:.0%} / {r['success_6']:.0%} "
            f"| {r['unsafe_insertions']} | {r['halts']} |"
        )
    return rows


def summarize(evidence: Path, models: Path, *, latency: bool = True) -> dict[str, Any]:
    """The figures of the CLI's checkpoints and trials files, printed as markdown rows."""
    from medvla_safety.runtime.trials import TrialsArtefact

    out: dict[str, Any] = {}
    for kind, (paper, rate) in PAPER.items():
        card = json.loads((models / kind / "medvla_e2e.json").read_text())
        t = card["training"]
        pol = load_policy(kind, models / kind)
        row: dict[str, Any] = {
            "parameters": card["parameters"],
            "demos": card["demos"],
            "training": {k: t[k] for k in ("steps_done", "steps_planned", "epochs", "seconds")},
            "loss": (round(t["loss_first"], 4), round(t["loss_last_tenth_mean"], 4)),
            "chunks": t.get("chunks", 1),
            "latency_ms": round(plant_latency(pol), 1) if latency else None,
            "paper": {"policy": paper, "success": rate},
            "runs": {},
        }
        pol.close()
        for f in sorted(evidence.rglob(f"trials-{kind}-*.json")):
            art = TrialsArtefact.read(f)
            s, p = art.summary, art.protocol
            faults = ",".join(f"{x['kind']}@{x['start']}" for x in p.faults) or "none"
            key = f"{'shielded' if p.shielded else 'unshielded'} / {faults}"
            row["runs"][key] = {
                "trials": s.trials,
                "success": s.successes,
                "success_rate": s.success_rate,
                "vs_paper": round(s.success_rate / rate, 2),
                "unsafe_insertions": s.unsafe_goal,
                "unsafe_executions": s.unsafe_executions,
                "halts": s.handovers + s.halted,
                "failed_inserts": s.goal_failed,
                "budget_exhausted": s.budget_exhausted,
                "halted_by": first_halts(art),
                "wall_s": s.wall_seconds,
            }
        out[kind] = row
        print(f"## {kind}: {json.dumps({k: v for k, v in row.items() if k != 'runs'})}")
        print(
            "| run | trials | success | unsafe insertions | halts | failed inserts | budget "
            "| halted by |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for key, r in row["runs"].items():
            print(
                f"| {key} | {r['trials']} | {r['success']} ({r['success_rate']:.0%}; paper "
                f"{rate:.0%}) | {r['unsafe_insertions']} | {r['halts']} | {r['failed_inserts']} "
                f"| {r['budget_exhausted']} | {r['halted_by']} |"
            )
    out["function_level"] = function_level(evidence)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--summarize", type=Path, help="a folder of the CLI's trials files")
    ap.add_argument("--models", type=Path, default=Path("out/e2e"), help="with --summarize")
    ap.add_argument("--merge", type=Path, help="with --summarize: a folder of chunk files")
    ap.add_argument(
        "--no-latency", action="store_true", help="with --summarize: do not time the policies"
    )
    ap.add_argument("--out", type=Path, default=Path("out/e2e-bench"))
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--minutes", type=float, default=4.0, help="training wall time per baseline")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--kinds", default="pi0,openvla")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    if args.summarize is not None:
        if args.merge is not None:
            merge_chunks(args.merge, args.summarize)
        summary = summarize(args.summarize, args.models, latency=not args.no_latency)
        (args.summarize / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return
    spec = load_spec("electrode-implantation-v1")
    demos_dir = args.out / "demos"
    if not (demos_dir / "medvla_e2e.json").is_file():
        recorded = record_demos(args.episodes, demos_dir)
        print(f"demos: {recorded.steps} steps, {recorded.outcomes}, {recorded.seconds} s")
    demos = demo_arrays(demos_dir)
    results: dict[str, Any] = {"demos": {"steps": len(demos), "episodes": demos.card.episodes}}
    holder: dict[str, Any] = {}
    results["expert"] = {
        sh: trials(
            spec, lambda: PlantExpert(spec, holder["plant"]), sh == "shielded", args.trials, holder
        )
        for sh in ("unshielded", "shielded")
    }
    print("low-level scripted expert", json.dumps(results["expert"]))
    for kind in args.kinds.split(","):
        ck = args.out / kind
        probe = train_baseline(kind, demos_dir, args.out / f"{kind}-probe", steps=20, batch_size=16)
        per_step = probe["training"]["seconds"] / 20
        steps = max(20, int(args.minutes * 60 / per_step * 0.9))  # the schedule fits the budget
        card = train_baseline(
            kind, demos_dir, ck, steps=steps, max_seconds=args.minutes * 60, batch_size=16
        )
        t = card["training"]
        pol = load_policy(kind, ck)
        row = {
            "parameters": card["parameters"],
            "train_seconds": t["seconds"],
            "steps": t["steps_done"],
            "epochs": t["epochs"],
            "loss_first": round(t["loss_first"], 4),
            "loss_last_tenth": round(t["loss_last_tenth_mean"], 4),
            "latency_ms": round(latency(pol, demos), 2),
        }
        for sh in ("unshielded", "shielded"):
            row[sh] = trials(
                spec, lambda k=kind, c=ck: load_policy(k, c), sh == "shielded", args.trials, holder
            )
        results[kind] = row
        print(kind, json.dumps(row))
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
