"""The pipeline: situations → views → Human Agent → dedup → Robot Agent → verification → set.

:func:`generate` runs it for a :class:`DatagenConfig`. The work is cut into shards of a fixed
size (so a seed gives the same data whatever the number of workers); each finished shard is
written atomically to ``OUT/.datagen-work/`` and a rerun with the same settings skips it, so a
killed run continues where it stopped. The dataset, card and summary are built in
``OUT/.datagen-stage/`` and moved into ``OUT`` only when everything is done.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from medvla_safety.canonical import stable_settings
from medvla_safety.loop import ProposerInput
from medvla_safety.spec import Spec, load_spec
from policy.data.dedup import DEFAULT_THRESHOLD
from policy.data.documents import TaskDocuments, load_task_documents
from policy.data.errors import DatagenError
from policy.data.shards import (
    atomic_write,
    read_json,
    read_views,
    remove,
    shard_done,
    views_path,
    write_manifest,
    write_views,
)
from policy.data.situations import Situation, SpecSituations
from policy.grammar import TripletBounds
from policy.prompt import COMPACT_PROMPT_VERSION, OBSERVATION_MODES, PROMPT_VERSIONS, prompt_for

__all__ = ["DATASET_VERSION", "DatagenConfig", "DatagenResult", "Stages", "generate"]

#: The layout of the dataset (columns and their meaning, docs/data.md). Bump on any change.
DATASET_VERSION = "medvla-datagen-v1"
WORK, STAGE = ".datagen-work", ".datagen-stage"
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class DatagenConfig:
    """Everything that decides a dataset (the work folder is keyed by it).

    Attributes:
        spec: A spec id or file with task documents beside it.
        samples: Situations to draw (before dedup and verification).
        out: The output folder.
        seed: The seed of everything random.
        observation: ``full`` or ``vision``.
        prompt_version: One of :data:`policy.prompt.PROMPT_VERSIONS`.
        image_size: Width and height of each view, pixels.
        dedup_threshold: Cosine at and above which two samples are near duplicates.
        embedder: ``minilm`` or ``model:PATH``.
        state_weight: Weight of the state in the pair similarity.
        splits: Shares of train, validation and test.
        shard_size: Samples per shard (part of the seed's identity: keep it for a resume).
        think_max_chars: Bound on the reasoning (as the decoding grammar's).
        answer_max_chars: Bound on the judgement.
        agent_server: OpenAI-compatible ``/v1`` URL for LLM agents (None: offline agents).
        agent_model: The served model's name.
        vision_readout: With ``observation="vision"``, the offline Robot Agent's reasoning
            opens with a readout of the views (:class:`~policy.data.robot.OfflineRobotAgent`).
            Left out of :meth:`settings` while off, so sets made before it keep their key.
    """

    spec: str
    samples: int
    out: str
    seed: int = 0
    observation: str = "full"
    prompt_version: str = COMPACT_PROMPT_VERSION
    image_size: int = 128
    dedup_threshold: float = DEFAULT_THRESHOLD
    embedder: str = "minilm"
    state_weight: float = 0.5
    splits: tuple[float, float, float] = (0.8, 0.1, 0.1)
    shard_size: int = 256
    think_max_chars: int = TripletBounds.think_max_chars
    answer_max_chars: int = TripletBounds.answer_max_chars
    agent_server: str | None = None
    agent_model: str | None = None
    vision_readout: bool = False

    def settings(self) -> dict[str, Any]:
        """The settings that decide the data (not where it goes; options still off left out)."""
        return stable_settings(self, exclude=("out",), later=_LATER_OPTIONS)

    def key(self) -> str:
        """Hash of the settings that decide the data (not where it goes)."""
        data = self.settings()
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


#: Options added after sets were made, with their off value: a set made without them keeps
#: its key and summary.
_LATER_OPTIONS: dict[str, Any] = {"vision_readout": False}


@dataclass
class Stages:
    """Swappable stages (factories, so each worker builds its own); None means the default.

    Attributes:
        situations: A :class:`~policy.data.situations.SituationSource`.
        renderer: Makes a :class:`~policy.data.render.Renderer`.
        human: Makes a :class:`~policy.data.human.HumanAgent`.
        embedder: An :class:`~policy.data.dedup.Embedder`.
        robot: Makes a :class:`~policy.data.robot.RobotAgent`.
        verifier: Makes a :class:`~policy.data.verify.Verifier`.
        transport: HTTP transport for the LLM agents (tests serve recorded responses).
    """

    situations: Any = None
    renderer: Callable[[], Any] | None = None
    human: Callable[[], Any] | None = None
    embedder: Any = None
    robot: Callable[[], Any] | None = None
    verifier: Callable[[], Any] | None = None
    transport: Any = None


@dataclass
class DatagenResult:
    """What a run made: where, and the summary (also ``OUT/summary.json``)."""

    out: Path
    summary: dict[str, Any] = field(default_factory=dict)


# ---- setup ---------------------------------------------------------------------------------


def _server(cfg: DatagenConfig, stages: Stages) -> Any:
    if cfg.agent_server is None:
        return None
    from policy.data.llm import AgentServer

    return AgentServer(cfg.agent_server, str(cfg.agent_model), transport=stages.transport)


def _check_config(cfg: DatagenConfig) -> None:
    if cfg.observation not in OBSERVATION_MODES:
        raise DatagenError(f"--observation must be full or vision, not {cfg.observation!r}")
    if cfg.vision_readout and cfg.observation != "vision":
        raise DatagenError("--vision-readout reads the views out: it needs --observation vision")
    if cfg.prompt_version not in PROMPT_VERSIONS:
        raise DatagenError(
            f"unknown --prompt-version {cfg.prompt_version!r}; use {', '.join(PROMPT_VERSIONS)}"
        )
    if (cfg.agent_server is None) != (cfg.agent_model is None):
        raise DatagenError("--agent-server and --agent-model go together")
    if len(cfg.splits) != 3 or any(s < 0 for s in cfg.splits) or abs(sum(cfg.splits) - 1) > 1e-6:
        raise DatagenError(
            f"the splits must be three non-negative shares summing to 1: {cfg.splits}"
        )
    if not 64 <= cfg.image_size <= 2048:
        raise DatagenError(
            f"--image-size must be 64 to 2048 pixels (what the plant renders), not {cfg.image_size}"
        )
    if cfg.shard_size < 1:
        raise DatagenError("the shard size must be positive")
    try:
        TripletBounds(cfg.think_max_chars, cfg.answer_max_chars)
    except ValueError as exc:
        raise DatagenError(str(exc)) from None
    if not (
        cfg.embedder == "minilm" or (cfg.embedder.startswith("model:") and len(cfg.embedder) > 6)
    ):
        raise DatagenError(f"unknown --embedder {cfg.embedder!r}; use minilm or model:PATH")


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


# ---- stage workers (top-level functions: they run in worker processes or on Ray) -----------


def _situation_dict(s: Situation) -> dict[str, Any]:
    return asdict(s)


def _render_shard(args: dict[str, Any]) -> dict[str, Any]:
    """Views and instructions for one shard; writes ``render/shard-K.{json,pkl}``."""
    from policy.data.render import SimRenderer, encode_png

    cfg = DatagenConfig(**args["config"])
    stages: Stages = args["stages"]
    meta_path, img_path = Path(args["meta"]), Path(args["images"])
    spec = load_spec(args["spec_file"])
    docs = load_task_documents(spec)
    renderer = stages.renderer() if stages.renderer else SimRenderer(cfg.image_size, cfg.image_size)
    human = stages.human() if stages.human else _default_human(docs, _server(cfg, stages))
    rows, images = [], []
    try:
        renderer.start(args["shard_seed"])
        for s in args["situations"]:
            sit = Situation(**s)
            rng = random.Random(f"human/{sit.seed}")
            instruction = human.instruct(sit, rng)
            frames = renderer.render(sit.state)
            images.append([encode_png(f) for f in frames])
            rows.append({**s, "instruction": instruction})
    finally:
        renderer.close()
        human.close()
    write_views(img_path, images)
    atomic_write(meta_path, json.dumps(rows).encode())
    write_manifest([meta_path, img_path])
    return {"shard": args["shard"], "n": len(rows)}


def _default_human(docs: TaskDocuments, server: Any) -> Any:
    from policy.data.human import LLMHumanAgent, OfflineHumanAgent

    return OfflineHumanAgent(docs) if server is None else LLMHumanAgent(docs, server)


def _observation(spec: Spec, row: Mapping[str, Any], images: tuple[Any, ...]) -> ProposerInput:
    state = row["state"]
    return ProposerInput.for_state(
        state,
        spec,
        observation_id=int(row["index"]),
        images=images,
        instruction=row["instruction"],
    )


def _robot_shard(args: dict[str, Any]) -> dict[str, Any]:
    """Triplets and verdicts for the kept samples of one shard; writes ``robot/shard-K.json``."""
    from policy.data.robot import LLMRobotAgent, OfflineRobotAgent, RobotInput
    from policy.data.verify import VerificationAgent

    cfg = DatagenConfig(**args["config"])
    stages: Stages = args["stages"]
    spec = load_spec(args["spec_file"])
    docs = load_task_documents(spec)
    bounds = TripletBounds(cfg.think_max_chars, cfg.answer_max_chars)
    server = _server(cfg, stages)
    if stages.robot:
        robot = stages.robot()
    elif server is None:
        robot = OfflineRobotAgent(spec, bounds, vision_readout=cfg.vision_readout)
    else:
        robot = LLMRobotAgent(spec, server, bounds)
    verifier = stages.verifier() if stages.verifier else VerificationAgent(spec, docs, bounds)
    images: list[list[bytes]] | None = None
    if server is not None or stages.robot is not None:
        images = read_views(Path(args["images"]))
    image_vars = frozenset(docs.image_variables)
    out = []
    try:
        for pos, row in args["rows"]:
            frames: tuple[Any, ...] = ("camera-1", "camera-2")
            if images is not None:
                from policy.images import to_pil_all

                frames = tuple(to_pil_all([_png(b) for b in images[pos]]))
            obs = _observation(spec, row, frames)
            prompt = prompt_for(
                obs,
                version=cfg.prompt_version,
                observation_mode=cfg.observation,
                spec=spec,
                bounds=bounds,
                image_variables=docs.image_variables,
            )
            raw = robot.respond(
                RobotInput(obs, prompt, cfg.observation, image_vars),
                random.Random(f"robot/{row['seed']}"),
            )
            verdict = verifier.verify(raw, row["state"])
            out.append(
                {
                    "index": row["index"],
                    "system": prompt.system,
                    "user": prompt.user,
                    "prompt_sha256": prompt.sha256,
                    "prompt_allowed": [f for f in spec.function_names if f in _shown(prompt)],
                    "raw": raw,
                    "hard": verdict.hard,
                    "constraint": verdict.constraint,
                    "semantic": verdict.semantic,
                    "reasons": list(verdict.reasons),
                }
            )
    finally:
        robot.close()
    atomic_write(Path(args["path"]), json.dumps(out).encode())
    write_manifest([Path(args["path"])])
    return {"shard": args["shard"], "n": len(out)}


def _png(data: bytes) -> Any:
    import io

    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _shown(prompt: Any) -> set[str]:
    """The functions the prompt shows as F(s) (its last ``F(s)`` / ``Executable now`` line)."""
    for line in reversed(prompt.user.splitlines()):
        for head in ("F(s): ", "Executable now, F(s_t): "):
            if line.startswith(head):
                return {x.strip() for x in line[len(head) :].split(",")}
    return set()


# ---- the run -------------------------------------------------------------------------------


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
        executor: Where shards run (:func:`medvla_safety.executor.make_executor`; default:
            this process).
        stages: Swapped-in stages (default: all built-in).
        progress: Called with (stage, done, total) as work finishes.
        overwrite: Replace a finished dataset, or an unfinished run with other settings.

    Raises:
        SpecError: The spec cannot be loaded.
        DatagenError: Bad settings, missing task documents, too few samples, an unreachable
            agent server (all before anything is written), or a failure while running.
    """
    from medvla_safety.executor import SerialExecutor

    t0 = time.perf_counter()
    stages = stages or Stages()
    executor = executor or SerialExecutor()
    _check_config(config)
    spec = load_spec(config.spec)
    docs = load_task_documents(spec)
    if spec.file is None:
        raise DatagenError(f"the spec {spec.id!r} must be loaded from a file")
    source = stages.situations or SpecSituations(spec, docs)
    plan = source.plan(config.samples, config.seed)
    if config.observation == "vision" and not docs.image_variables:
        raise DatagenError(
            f"--observation vision: the spec {spec.id!r} names no task.image_variables"
        )
    server = _server(config, stages)
    if server is not None:
        from policy.data.llm import ChatClient

        client = ChatClient(server)
        try:
            client.check()
        finally:
            client.close()
    embedder = stages.embedder
    if embedder is None:
        from policy.data.dedup import make_embedder

        embedder = make_embedder(config.embedder)

    out = _prepare_out(config, overwrite)
    work = out / WORK
    timings: dict[str, float] = {"plan": time.perf_counter() - t0}

    # stage 1+2: views and instructions, by shard
    t = time.perf_counter()
    size = config.shard_size
    shards = [plan[i : i + size] for i in range(0, len(plan), size)]
    cfg_dict = asdict(config)
    # what workers get: the factories, never the embedder or the planner (they stay here)
    shipped = replace(stages, embedder=None, situations=None)
    jobs, done = [], 0
    for k, shard in enumerate(shards):
        meta, imgs = work / "render" / f"shard-{k:05d}.json", views_path(work, k)
        if shard_done([meta, imgs]):
            done += 1
            continue
        remove([meta, imgs])  # missing, half-written or not matching its manifest: made again
        jobs.append(
            {
                "config": cfg_dict,
                "stages": shipped,
                "spec_file": spec.file,
                "shard": k,
                "shard_seed": random.Random(f"render/{config.seed}/{k}").getrandbits(32),
                "situations": [_situation_dict(s) for s in shard],
                "meta": str(meta),
                "images": str(imgs),
            }
        )
    resumed = done
    _map(executor, _render_shard, jobs, "situations", done, len(shards), progress)
    rows: list[dict[str, Any]] = []
    where: dict[int, tuple[int, int]] = {}
    for k in range(len(shards)):
        for pos, r in enumerate(_rows(read_json(work / "render" / f"shard-{k:05d}.json"))):
            where[int(r["index"])] = (k, pos)
            rows.append(r)
    timings["situations"] = time.perf_counter() - t

    # stage 3: dedup
    t = time.perf_counter()
    from policy.data.dedup import dedup, pair_embeddings

    if progress:
        progress("dedup", 0, 1)
    vectors = pair_embeddings(
        embedder,
        spec,
        [r["instruction"] for r in rows],
        [r["state"] for r in rows],
        config.state_weight,
    )
    kept, dropped = dedup(vectors, [r["label"] for r in rows], config.dedup_threshold)
    if progress:
        progress("dedup", 1, 1)
    timings["dedup"] = time.perf_counter() - t

    # stage 4+5: robot and verification, by shard
    t = time.perf_counter()
    kept_by_shard: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    for i in kept:
        k, pos = where[int(rows[i]["index"])]
        kept_by_shard.setdefault(k, []).append((pos, rows[i]))
    jobs, done = [], 0
    for k in range(len(shards)):
        path = work / "robot" / f"shard-{k:05d}.json"
        if shard_done([path]):
            done += 1
            continue
        remove([path])
        jobs.append(
            {
                "config": cfg_dict,
                "stages": shipped,
                "spec_file": spec.file,
                "shard": k,
                "rows": kept_by_shard.get(k, []),
                "path": str(path),
                "images": str(views_path(work, k)),
            }
        )
    resumed_robot = done
    _map(executor, _robot_shard, jobs, "robot+verify", done, len(shards), progress)
    targets: dict[int, dict[str, Any]] = {}
    for k in range(len(shards)):
        for r in _rows(read_json(work / "robot" / f"shard-{k:05d}.json")):
            targets[int(r["index"])] = r
    timings["robot+verify"] = time.perf_counter() - t

    # stage 6: the set, the card, the summary
    t = time.perf_counter()
    from policy.data.dataset import write_outputs

    by_index = {int(r["index"]): r for r in rows}
    accepted = [{**by_index[i], **targets[i]} for i in sorted(targets) if targets[i]["semantic"]]
    rejected = [
        {**by_index[i], **targets[i]} for i in sorted(targets) if not targets[i]["semantic"]
    ]
    split_of = _split(accepted, config.splits, config.seed)
    for r in accepted:
        r["split"] = split_of[int(r["index"])]
    stage_dir = out / STAGE
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir()
    counts = {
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
        "resumed_shards": {"situations": resumed, "robot+verify": resumed_robot},
    }
    summary = write_outputs(
        stage_dir,
        work,
        spec,
        docs,
        config,
        accepted,
        rejected,
        counts,
        where,
        {
            "embedder": getattr(embedder, "name", type(embedder).__name__),
            "agents": "offline" if server is None else server.describe(),
        },
    )
    timings["write"] = time.perf_counter() - t
    summary["seconds"] = {k: round(v, 3) for k, v in timings.items()}
    summary["seconds"]["total"] = round(time.perf_counter() - t0, 3)
    atomic_write(stage_dir / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    for item in sorted(stage_dir.iterdir(), key=lambda p: p.name == "summary.json"):
        target = out / item.name
        if target.exists():
            shutil.rmtree(target) if target.is_dir() else target.unlink()
        os.replace(item, target)
    stage_dir.rmdir()
    # summary.json last: its presence says the dataset is complete
    shutil.rmtree(work)
    return DatagenResult(out, summary)


def _level(r: Mapping[str, Any]) -> str:
    for name in ("hard", "constraint", "semantic"):
        if r.get(name) is False:
            return name
    return "unknown"
