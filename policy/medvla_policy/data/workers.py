"""The stage workers of ``datagen``: top-level functions, so they run in worker processes or Ray.

:func:`render_shard` draws the views and instructions of one shard; :func:`robot_shard` asks
the Robot Agent for each kept sample's triplet and has the Verification Agent judge it. Each
writes its shard atomically with a manifest, so a rerun reuses it.
"""

from __future__ import annotations

import json
import random
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from medvla_policy.data.config import DatagenConfig, Stages
from medvla_policy.data.documents import TaskDocuments, load_task_documents
from medvla_policy.data.render import CAMERA_FAULTS
from medvla_policy.data.shards import atomic_write, read_views, write_manifest, write_views
from medvla_policy.data.situations import Situation
from medvla_policy.model.grammar import TripletBounds
from medvla_policy.prompt import prompt_for
from medvla_policy.roi import ROI_VERSION, roi_digest
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = ["render_shard", "robot_shard", "server_for", "situation_dict"]


def server_for(cfg: DatagenConfig, stages: Stages) -> Any:
    """The LLM agents' server of ``cfg`` (None: the offline agents)."""
    if cfg.agent_server is None:
        return None
    from medvla_policy.data.llm import AgentServer

    return AgentServer(cfg.agent_server, str(cfg.agent_model), transport=stages.transport)


def situation_dict(s: Situation) -> dict[str, Any]:
    """A situation as the plain dict a worker is sent."""
    return asdict(s)


def render_shard(args: dict[str, Any]) -> dict[str, Any]:
    """Views and instructions for one shard; writes ``render/shard-K.{json,pkl}``."""
    from medvla_policy.data.render import SimRenderer, encode_png

    cfg = DatagenConfig(**args["config"])
    stages: Stages = args["stages"]
    meta_path, img_path = Path(args["meta"]), Path(args["images"])
    spec = load_spec(args["spec_file"])
    docs = load_task_documents(spec)
    renderer = (
        stages.renderer()
        if stages.renderer
        else SimRenderer(cfg.image_size, cfg.image_size, roi=cfg.roi)
    )
    human = stages.human() if stages.human else _default_human(docs, server_for(cfg, stages))
    rows, images = [], []
    try:
        renderer.start(args["shard_seed"])
        for s in args["situations"]:
            sit = Situation(**s)
            rng = random.Random(f"human/{sit.seed}")
            instruction = human.instruct(sit, rng)
            extra: dict[str, Any] = {}
            state = dict(sit.state)
            if cfg.camera_faults and not state.get("camera_ok", True):
                extra["camera_fault"] = CAMERA_FAULTS[sit.seed % len(CAMERA_FAULTS)]
            frames = renderer.render({**state, **extra})
            if cfg.roi:
                extra.update(roi_version=ROI_VERSION, roi_sha256=roi_digest(frames[2:]))
            images.append([encode_png(f) for f in frames])
            rows.append({**s, "instruction": instruction, **extra})
    finally:
        renderer.close()
        human.close()
    write_views(img_path, images)
    atomic_write(meta_path, json.dumps(rows).encode())
    write_manifest([meta_path, img_path])
    return {"shard": args["shard"], "n": len(rows)}


def _default_human(docs: TaskDocuments, server: Any) -> Any:
    from medvla_policy.data.human import LLMHumanAgent, OfflineHumanAgent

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


def robot_shard(args: dict[str, Any]) -> dict[str, Any]:
    """Triplets and verdicts for the kept samples of one shard; writes ``robot/shard-K.json``."""
    from medvla_policy.data.robot import LLMRobotAgent, OfflineRobotAgent, RobotInput
    from medvla_policy.data.verify import VerificationAgent

    cfg = DatagenConfig(**args["config"])
    stages: Stages = args["stages"]
    spec = load_spec(args["spec_file"])
    docs = load_task_documents(spec)
    bounds = TripletBounds(cfg.think_max_chars, cfg.answer_max_chars)
    server = server_for(cfg, stages)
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
            if cfg.roi:
                frames += ("roi-1", "roi-2")
            if images is not None:
                from medvla_policy.model.images import to_pil_all

                frames = tuple(to_pil_all([_png(b) for b in images[pos]]))
            obs = _observation(spec, row, frames)
            prompt = prompt_for(
                obs,
                version=cfg.prompt_version,
                observation_mode=cfg.observation,
                spec=spec,
                bounds=bounds,
                image_variables=docs.image_variables,
                roi=cfg.roi,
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
                    "prompt_allowed": list(prompt.shown),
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
