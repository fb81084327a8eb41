"""The pipeline: situations → views → Human Agent → dedup → Robot Agent → verification → set.

:func:`generate` runs it for a :class:`DatagenConfig`. The work is cut into shards of a fixed
size (so a seed gives the same data whatever the number of workers); each finished shard is
written atomically to ``OUT/.datagen-work/`` and a rerun with the same settings skips it, so a
killed run continues where it stopped. The dataset, card and summary are built in
``OUT/.datagen-stage/`` and moved into ``OUT`` only when everything is done.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from medvla_policy.data.config import DATASET_VERSION, DatagenConfig, Stages, check_config
from medvla_policy.data.documents import TaskDocuments, load_task_documents
from medvla_policy.data.errors import DatagenError
from medvla_policy.data.shards import atomic_write, read_json, remove, shard_done, views_path
from medvla_policy.data.situations import SpecSituations
from medvla_policy.data.workers import render_shard, robot_shard, server_for, situation_dict
from medvla_safety.outputs.evidence.learning import DatasetSummary
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = ["DATASET_VERSION", "DatagenConfig", "DatagenResult", "Stages", "generate"]

WORK, STAGE = ".datagen-work", ".datagen-stage"
Progress = Callable[[str, int, int], None]


@dataclass
class DatagenResult:
    """What a run made: where, and the summary (also ``OUT/summary.json``)."""

    out: Path
    summary: DatasetSummary


def _prepare_out(cfg: DatagenConfig, overwrite: bool) -> Path:
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise DatagenError(f"--out {out} is a file, not a folder")
    if (out / "summary.json").exists():
        if not overwrite:
            raise DatagenError(f"{out} already holds a dataset; pass --overwrite to replace it")
        for name in ("dataset", "parquet", "plots", "README.md", "summary.json", "rejected.jsonl"):
            p = out / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    work = out / WORK
    marker = work / "config.json"
    if marker.exists():
        old = json.loads(marker.read_text(encoding="utf-8"))
        if old.get("key") != cfg.key():
            if not overwrite:
                raise DatagenError(
                    f"{work} holds an unfinished run with other settings; rerun with those, "
                    "or pass --overwrite to start again"
                )
            shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    for sub in ("render", "robot"):
        (work / sub).mkdir(exist_ok=True)
    if not marker.exists():
        data = {"key": cfg.key(), "config": asdict(cfg)}
        atomic_write(marker, (json.dumps(data, indent=2) + "\n").encode())
    return out


# ---- the run -----------------------------------------------------------------------------


def _map(
    executor: Any,
    fn: Callable[[Any], Any],
    jobs: list[Any],
    stage: str,
    done: int,
    total: int,
    progress: Progress | None,
) -> None:
    if progress:
        progress(stage, done, total)
    if not jobs:
        return

    def tick(k: int, _n: int) -> None:
        if progress:
            progress(stage, done + k, total)

    executor.map(fn, jobs, tick)


def _rows(data: Any) -> list[dict[str, Any]]:
    if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
        raise DatagenError("a resume shard does not hold a list of rows; rerun with --overwrite")
    return data


def _split(rows: Sequence[Mapping[str, Any]], shares: Sequence[float], seed: int) -> dict[int, str]:
    """Stratified by label, exact in total.

    Each label's samples are shuffled and ranked from 0 to 1; all samples are then ordered by
    rank and cut by the shares (train the lowest ranks, test the highest), so every split holds
    about its share of every label, and the totals are the shares of the whole set.
    """
    by_label: dict[str, list[int]] = {}
    for r in rows:
        by_label.setdefault(r["label"], []).append(int(r["index"]))
    ranked: list[tuple[float, str, int]] = []
    for label in sorted(by_label):
        ids = sorted(by_label[label])
        random.Random(f"split/{seed}/{label}").shuffle(ids)
        ranked += [((k + 0.5) / len(ids), label, i) for k, i in enumerate(ids)]
    ranked.sort()
    n = len(ranked)
    n_test, n_val = round(n * shares[2]), round(n * shares[1])
    n_train = n - n_val - n_test
    out: dict[int, str] = {}
    for pos, (_rank, _label, i) in enumerate(ranked):
        out[i] = "train" if pos < n_train else "validation" if pos < n_train + n_val else "test"
    return out


@dataclass
class _Run:
    """One run's fixed parts, shared by its stages."""

    config: DatagenConfig
    spec: Spec
    docs: TaskDocuments
    work: Path
    shipped: Stages  # what workers get: the factories, never the embedder or the planner
    shards: list[Any]
    progress: Progress | None

    def job(self, k: int, **extra: Any) -> dict[str, Any]:
        return {
            "config": asdict(self.config),
            "stages": self.shipped,
            "spec_file": self.spec.file,
            "shard": k,
            **extra,
        }


def _render_stage(run: _Run, executor: Any) -> tuple[list[dict[str, Any]], dict[int, Any], int]:
    """Stages 1+2, views and instructions by shard: the rows, where each is, shards reused."""
    jobs, done = [], 0
    for k, shard in enumerate(run.shards):
        meta, imgs = run.work / "render" / f"shard-{k:05d}.json", views_path(run.work, k)
        if shard_done([meta, imgs]):
            done += 1
            continue
        remove([meta, imgs])  # missing, half-written or not matching its manifest: made again
        seed = random.Random(f"render/{run.config.seed}/{k}").getrandbits(32)
        jobs.append(
            run.job(
                k,
                shard_seed=seed,
                situations=[situation_dict(s) for s in shard],
                meta=str(meta),
                images=str(imgs),
            )
        )
    _map(executor, render_shard, jobs, "situations", done, len(run.shards), run.progress)
    rows: list[dict[str, Any]] = []
    where: dict[int, tuple[int, int]] = {}
    for k in range(len(run.shards)):
        for pos, r in enumerate(_rows(read_json(run.work / "render" / f"shard-{k:05d}.json"))):
            where[int(r["index"])] = (k, pos)
            rows.append(r)
    return rows, where, done


def _dedup_stage(
    run: _Run, embedder: Any, rows: list[dict[str, Any]]
) -> tuple[list[int], list[int]]:
    """Stage 3: the kept and the dropped near duplicates (positions in ``rows``)."""
    from medvla_policy.data.dedup import dedup, pair_embeddings

    if run.progress:
        run.progress("dedup", 0, 1)
    vectors = pair_embeddings(
        embedder,
        run.spec,
        [r["instruction"] for r in rows],
        [r["state"] for r in rows],
        run.config.state_weight,
    )
    kept, dropped = dedup(vectors, [r["label"] for r in rows], run.config.dedup_threshold)
    if run.progress:
        run.progress("dedup", 1, 1)
    return list(kept), list(dropped)


def _robot_stage(
    run: _Run,
    executor: Any,
    kept_rows: list[dict[str, Any]],
    where: dict[int, tuple[int, int]],
) -> tuple[dict[int, dict[str, Any]], int]:
    """Stages 4+5, robot and verification by shard: the targets by index, shards reused."""
    kept_by_shard: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    for r in kept_rows:
        k, pos = where[int(r["index"])]
        kept_by_shard.setdefault(k, []).append((pos, r))
    jobs, done = [], 0
    for k in range(len(run.shards)):
        path = run.work / "robot" / f"shard-{k:05d}.json"
        if shard_done([path]):
            done += 1
            continue
        remove([path])
        jobs.append(
            run.job(
                k,
                rows=kept_by_shard.get(k, []),
                path=str(path),
                images=str(views_path(run.work, k)),
            )
        )
    _map(executor, robot_shard, jobs, "robot+verify", done, len(run.shards), run.progress)
    targets: dict[int, dict[str, Any]] = {}
    for k in range(len(run.shards)):
        for r in _rows(read_json(run.work / "robot" / f"shard-{k:05d}.json")):
            targets[int(r["index"])] = r
    return targets, done


def _counts(
    rows: list[dict[str, Any]],
    dropped: list[int],
    kept: list[int],
    accepted: list[dict[str, Any]],
    rejected: list[dict[str, Any]],
    resumed: dict[str, int],
) -> dict[str, Any]:
    return {
        "sampled": len(rows),
        "by_kind": dict(Counter(r["kind"] for r in rows)),
        "deduplicated": len(dropped),
        "retained": len(kept),
        "rejected": len(rejected),
        "rejected_by_level": dict(Counter(_level(r) for r in rejected)),
        "rejected_by_reason": dict(
            Counter(x.split(" (")[0] for r in rejected for x in r["reasons"])
        ),
        "accepted": len(accepted),
        "resumed_shards": resumed,
    }


def _publish(out: Path, stage_dir: Path, work: Path, summary: DatasetSummary) -> None:
    """Move the staged set into ``out``, ``summary.json`` last: its presence says it is done."""
    atomic_write(stage_dir / "summary.json", (summary.model_dump_json(indent=2) + "\n").encode())
    for item in sorted(stage_dir.iterdir(), key=lambda p: p.name == "summary.json"):
        target = out / item.name
        if target.exists():
            shutil.rmtree(target) if target.is_dir() else target.unlink()
        os.replace(item, target)
    stage_dir.rmdir()
    shutil.rmtree(work)


def _checked_setup(config: DatagenConfig, stages: Stages) -> tuple[Spec, TaskDocuments, Any]:
    """The spec, its task documents and the agent server, all checked before any writing."""
    check_config(config)
    spec = load_spec(config.spec)
    docs = load_task_documents(spec)
    if spec.file is None:
        raise DatagenError(f"the spec {spec.id!r} must be loaded from a file")
    if config.observation == "vision" and not docs.image_variables:
        raise DatagenError(
            f"--observation vision: the spec {spec.id!r} names no task.image_variables"
        )
    server = server_for(config, stages)
    if server is not None:
        from medvla_policy.data.llm import ChatClient

        client = ChatClient(server)
        try:
            client.check()
        finally:
            client.close()
    return spec, docs, server


def generate(
    config: DatagenConfig,
    *,
    executor: Any = None,
    stages: Stages | None = None,
    progress: Progress | None = None,
    overwrite: bool = False,
) -> DatagenResult:
    """Make a verified, deduplicated, documented training set (see the module docstring).

    Args:
        config: The settings.
        executor: Where shards run (:func:`medvla_safety.analysis.executor.make_executor`; default:
            this process).
        stages: Swapped-in stages (default: all built-in).
        progress: Called with (stage, done, total) as work finishes.
        overwrite: Replace a finished dataset, or an unfinished run with other settings.

    Raises:
        SpecError: The spec cannot be loaded.
        DatagenError: Bad settings, missing task documents, too few samples, an unreachable
            agent server (all before anything is written), or a failure while running.
    """
    from medvla_safety.analysis.executor import SerialExecutor

    t0 = time.perf_counter()
    stages = stages or Stages()
    executor = executor or SerialExecutor()
    spec, docs, server = _checked_setup(config, stages)
    plan = (stages.situations or SpecSituations(spec, docs)).plan(config.samples, config.seed)
    embedder = stages.embedder
    if embedder is None:
        from medvla_policy.data.dedup import make_embedder

        embedder = make_embedder(config.embedder)

    out = _prepare_out(config, overwrite)
    size = config.shard_size
    run = _Run(
        config,
        spec,
        docs,
        out / WORK,
        replace(stages, embedder=None, situations=None),
        [plan[i : i + size] for i in range(0, len(plan), size)],
        progress,
    )
    timings: dict[str, float] = {"plan": time.perf_counter() - t0}
    t = time.perf_counter()
    rows, where, resumed = _render_stage(run, executor)
    timings["situations"] = time.perf_counter() - t
    t = time.perf_counter()
    kept, dropped = _dedup_stage(run, embedder, rows)
    timings["dedup"] = time.perf_counter() - t
    t = time.perf_counter()
    targets, resumed_robot = _robot_stage(run, executor, [rows[i] for i in kept], where)
    timings["robot+verify"] = time.perf_counter() - t

    # stage 6: the set, the card, the summary
    t = time.perf_counter()
    from medvla_policy.data.dataset import write_outputs

    by_index = {int(r["index"]): r for r in rows}
    judged = [{**by_index[i], **targets[i]} for i in sorted(targets)]
    accepted = [r for r in judged if r["semantic"]]
    rejected = [r for r in judged if not r["semantic"]]
    split_of = _split(accepted, config.splits, config.seed)
    for r in accepted:
        r["split"] = split_of[int(r["index"])]
    stage_dir = out / STAGE
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir()
    resumed_by = {"situations": resumed, "robot+verify": resumed_robot}
    summary = write_outputs(
        stage_dir,
        run.work,
        spec,
        docs,
        config,
        accepted,
        rejected,
        _counts(rows, dropped, kept, accepted, rejected, resumed_by),
        where,
        {
            "embedder": getattr(embedder, "name", type(embedder).__name__),
            "agents": "offline" if server is None else server.describe(),
        },
    )
    timings["write"] = time.perf_counter() - t
    seconds = {k: round(v, 3) for k, v in timings.items()}
    seconds["total"] = round(time.perf_counter() - t0, 3)
    summary = summary.model_copy(update={"seconds": seconds})
    _publish(out, stage_dir, run.work, summary)
    return DatagenResult(out, summary)


def _level(r: Mapping[str, Any]) -> str:
    for name in ("hard", "constraint", "semantic"):
        if r.get(name) is False:
            return name
    return "unknown"
