"""What decides a ``datagen`` set (:class:`DatagenConfig`), its checks, and the swappable stages."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from medvla_policy.data.dedup import DEFAULT_THRESHOLD
from medvla_policy.data.errors import DatagenError
from medvla_policy.model.grammar import TripletBounds
from medvla_policy.prompt import COMPACT_PROMPT_VERSION, OBSERVATION_MODES, PROMPT_VERSIONS
from medvla_safety.canonical import stable_settings
from medvla_safety.outputs.evidence.learning import DATASET_FORMAT

__all__ = ["DATASET_VERSION", "DatagenConfig", "Stages", "check_config"]

#: The layout of the dataset (columns and their meaning, docs/data.md). Bump on any change.
DATASET_VERSION = DATASET_FORMAT


@dataclass(frozen=True)
class DatagenConfig:
    """Everything that decides a dataset (the work folder is keyed by it).

    Attributes:
        spec: A spec id or file with task documents beside it.
        samples: Situations to draw (before dedup and verification).
        out: The output folder.
        seed: The seed of everything random.
        observation: ``full`` or ``vision``.
        prompt_version: One of :data:`medvla_policy.prompt.PROMPT_VERSIONS`.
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
            opens with a readout of the views
            (:class:`~medvla_policy.data.robot.OfflineRobotAgent`). Left out of :meth:`settings`
            while off, so sets made before it keep their key.
        roi: With ``observation="vision"``, each row also carries the two cameras' ROI images
            (:mod:`medvla_policy.roi`, after the views) and their ``roi_sha256``.
        camera_faults: Camera-down rows fail black, frozen or noisy (by the situation's seed)
            instead of always black.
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
    roi: bool = False
    camera_faults: bool = False

    def settings(self) -> dict[str, Any]:
        """The settings that decide the data (not where it goes; options still off left out)."""
        return stable_settings(self, exclude=("out",), later=_LATER_OPTIONS)

    def key(self) -> str:
        """Hash of the settings that decide the data (not where it goes)."""
        data = self.settings()
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


#: Options added after sets were made, with their off value: a set made without them keeps
#: its key and summary.
_LATER_OPTIONS: dict[str, Any] = {"vision_readout": False, "roi": False, "camera_faults": False}


@dataclass
class Stages:
    """Swappable stages (factories, so each worker builds its own); None means the default.

    Attributes:
        situations: A :class:`~medvla_policy.data.situations.SituationSource`.
        renderer: Makes a :class:`~medvla_policy.data.render.Renderer`.
        human: Makes a :class:`~medvla_policy.data.human.HumanAgent`.
        embedder: An :class:`~medvla_policy.data.dedup.Embedder`.
        robot: Makes a :class:`~medvla_policy.data.robot.RobotAgent`.
        verifier: Makes a :class:`~medvla_policy.data.verify.Verifier`.
        transport: HTTP transport for the LLM agents (tests serve recorded responses).
    """

    situations: Any = None
    renderer: Callable[[], Any] | None = None
    human: Callable[[], Any] | None = None
    embedder: Any = None
    robot: Callable[[], Any] | None = None
    verifier: Callable[[], Any] | None = None
    transport: Any = None


def check_config(cfg: DatagenConfig) -> None:
    """Refuse bad settings before anything is loaded or written.

    Raises:
        DatagenError: The first bad setting, and what it takes.
    """
    if cfg.observation not in OBSERVATION_MODES:
        raise DatagenError(f"--observation must be full or vision, not {cfg.observation!r}")
    if cfg.vision_readout and cfg.observation != "vision":
        raise DatagenError("--vision-readout reads the views out: it needs --observation vision")
    if cfg.roi and cfg.observation != "vision":
        raise DatagenError(
            "--roi adds image crops for the model to read: it needs --observation vision"
        )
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
