"""Shared fixtures of the data-pipeline tests: one MiniLM embedder, one small generated set."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("datasets")
pytest.importorskip("faiss")
pytest.importorskip("mujoco")

#: A live state with usable views and the needle 40 um off on x (the expert aligns).
MISALIGNED = {
    "camera_ok": True,
    "exposure": 0.5,
    "focus": 0.8,
    "range_initialized": True,
    "err_x_um": 40.0,
    "err_y_um": -3.0,
    "estop_latched": False,
    "phase": "aligning",
    "inserted": False,
    "rounds_used": 0,
}
SMALL = {"samples": 28, "shard_size": 8, "image_size": 64}


@pytest.fixture(scope="session")
def embedder() -> Any:
    import torch

    torch.set_num_threads(1)
    from medvla_policy.data.dedup import MiniLMEmbedder

    return MiniLMEmbedder()


def make(out: Path, embedder: Any, stages: Any = None, **overrides: Any) -> Any:
    from medvla_policy.data import DatagenConfig, Stages, generate

    config = DatagenConfig(
        **{"spec": "electrode-implantation-v1", "out": str(out), **SMALL, **overrides}
    )
    return generate(config, stages=stages or Stages(embedder=embedder))


@pytest.fixture(scope="session")
def small_set(tmp_path_factory: pytest.TempPathFactory, embedder: Any) -> Any:
    return make(tmp_path_factory.mktemp("datagen") / "out", embedder)
