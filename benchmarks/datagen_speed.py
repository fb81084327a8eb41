"""Data generation: 30,000 samples with the offline agents, dedup of 30,000, the dedup curve.

Run: MUJOCO_GL=egl python benchmarks/datagen_speed.py [--samples 3000] [--dedup 30000] [--jobs 2]

Targets (issue 8): 30,000 samples on 2 cores in <= 15 minutes (measured on --samples and
extrapolated linearly when smaller, as printed); dedup of 30,000 samples in <= 60 s; the share
dedup removes at the chosen threshold, from the measured curve. Baselines measured in the same
run: the whole pipeline in one process (serial) against --jobs worker processes; FAISS range
search against an all-pairs numpy similarity matrix.
"""

from __future__ import annotations

import argparse
import os
import random
import tempfile
import time
from pathlib import Path

THRESHOLDS = (0.9, 0.95, 0.97, 0.98, 0.99, 0.995, 0.999)


def run(samples: int, executor: str, jobs: int, out: Path, embedder: object) -> dict[str, float]:
    from medvla_policy.data import DatagenConfig, Stages, generate
    from medvla_safety.analysis.executor import make_executor

    cfg = DatagenConfig(spec="electrode-implantation-v1", samples=samples, out=str(out))
    t = time.perf_counter()
    result = generate(
        cfg,
        executor=make_executor(executor, jobs=jobs),
        stages=Stages(embedder=embedder),
        overwrite=True,
    )
    seconds = time.perf_counter() - t
    s = result.summary.seconds
    print(
        f"  {executor:6s} jobs={jobs}: {samples} samples in {seconds:.1f} s "
        f"({samples / seconds:.1f}/s; stages {s})"
    )
    return {**s, "wall": seconds}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--serial-samples", type=int, default=600)
    ap.add_argument("--dedup", type=int, default=30000)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    import numpy as np
    import torch

    torch.set_num_threads(max(1, args.jobs))
    from medvla_policy.data.dedup import DEFAULT_THRESHOLD, MiniLMEmbedder, dedup, pair_embeddings
    from medvla_policy.data.documents import load_task_documents
    from medvla_policy.data.human import OfflineHumanAgent
    from medvla_policy.data.situations import SpecSituations
    from medvla_safety.runtime.spec import load_spec

    print(f"machine: {os.cpu_count()} cores, torch threads {torch.get_num_threads()}")
    embedder = MiniLMEmbedder()
    spec = load_spec("electrode-implantation-v1")

    print("== generation (offline agents, 128 px views)")
    with tempfile.TemporaryDirectory() as tmp:
        serial = run(args.serial_samples, "serial", 1, Path(tmp) / "serial", embedder)
        local = run(args.samples, "local", args.jobs, Path(tmp) / "local", embedder)
    per_serial = serial["wall"] / args.serial_samples
    per_local = local["wall"] / args.samples
    projected = per_local * 30000
    linear = sum(local[k] for k in ("situations", "robot+verify", "write")) / args.samples
    print(
        f"  speed-up of {args.jobs} processes over one: {per_serial / per_local:.2f}x; "
        f"30,000 samples projected from {args.samples}: {projected / 60:.1f} min "
        f"(target <= 15 min: {'met' if projected <= 900 else 'NOT met'})"
    )

    print(f"== dedup of {args.dedup} samples (MiniLM + state features, FAISS)")
    plan = SpecSituations(spec).plan(args.dedup, seed=0)
    human = OfflineHumanAgent(load_task_documents(spec))
    texts = [human.instruct(s, random.Random(f"human/{s.seed}")) for s in plan]
    states = [s.state for s in plan]
    labels = [s.label for s in plan]
    t = time.perf_counter()
    vectors = pair_embeddings(embedder, spec, texts, states)
    t_embed = time.perf_counter() - t
    t = time.perf_counter()
    kept, _ = dedup(vectors, labels, DEFAULT_THRESHOLD)
    t_search = time.perf_counter() - t
    total = t_embed + t_search
    print(
        f"  {len(set(texts))} distinct instructions; embed {t_embed:.1f} s, "
        f"search {t_search:.1f} s, "
        f"total {total:.1f} s (target <= 60 s: {'met' if total <= 60 else 'NOT met'})"
    )
    t = time.perf_counter()
    for lab in sorted(set(labels)):  # baseline: all-pairs similarity in numpy, per label
        rows = [i for i, x in enumerate(labels) if x == lab]
        sub = vectors[rows]
        _ = (sub @ sub.T) >= DEFAULT_THRESHOLD
    t_numpy = time.perf_counter() - t
    print(
        f"  baseline all-pairs numpy: {t_numpy:.1f} s; "
        f"FAISS range search {t_numpy / t_search:.1f}x faster"
    )
    by_stage = linear * 30000 + total + local["plan"]
    print(
        f"  30,000 samples projected by stage (the linear stages from --samples, dedup as "
        f"measured here at {args.dedup}): {by_stage / 60:.1f} min "
        f"(target <= 15 min: {'met' if by_stage <= 900 else 'NOT met'})"
    )
    print("  share removed by threshold:")
    for thr in THRESHOLDS:
        kept, _ = dedup(vectors, labels, thr)
        print(f"    {thr:6.3f}: {1 - len(kept) / len(plan):6.1%} removed")
    _ = np


if __name__ == "__main__":
    main()
