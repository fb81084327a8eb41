"""Shared fixtures of the training and evaluation tests: one small generated set."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("datasets")
pytest.importorskip("faiss")
pytest.importorskip("mujoco")
pytest.importorskip("transformers")
# The trainer imports triton; load it before the fixture renders with Mesa (whose LLVM would
# make a later triton import crash, see medvla_policy.model.stack).
pytest.importorskip("transformers.trainer")


class _StateEmbedder:
    """A cheap deterministic text embedder (dedup keys on the state half anyway here)."""

    name = "test-bytes"
    dim = 8

    def embed(self, texts: list[str]) -> Any:
        import numpy as np

        out = np.zeros((len(texts), self.dim), dtype=np.float32)
        for i, t in enumerate(texts):
            for j, ch in enumerate(t.encode()[:64]):
                out[i, (ch + j) % self.dim] += 1.0
        out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
        return out


@pytest.fixture(scope="session")
def train_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    torch.set_num_threads(1)
    from medvla_policy.data import DatagenConfig, Stages, generate

    out = tmp_path_factory.mktemp("train-data") / "data"
    config = DatagenConfig(
        spec="electrode-implantation-v1",
        out=str(out),
        samples=48,
        shard_size=16,
        image_size=64,
        seed=3,
    )
    generate(config, stages=Stages(embedder=_StateEmbedder()))
    return out


@pytest.fixture(scope="session")
def roi_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny vision-mode set with the ROI images and camera faults (16 samples, 64 px)."""
    import torch

    torch.set_num_threads(1)
    from medvla_policy.data import DatagenConfig, Stages, generate

    out = tmp_path_factory.mktemp("roi-data") / "data"
    config = DatagenConfig(
        spec="electrode-implantation-v1",
        out=str(out),
        samples=16,
        shard_size=16,
        image_size=64,
        seed=5,
        observation="vision",
        roi=True,
        camera_faults=True,
        vision_readout=True,
    )
    generate(config, stages=Stages(embedder=_StateEmbedder()))
    return out
