"""Synthetic demonstrations for the baselines' unit tests (no simulator needed)."""

from __future__ import annotations

import numpy as np
import pytest

from medvla_policy.e2e.train import DemoArrays
from medvla_safety.outputs.evidence.learning import DemosCard
from medvla_safety.runtime.spec import load_spec


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def synthetic_demos(n: int = 48, size: int = 28, seed: int = 0) -> DemoArrays:
    """Rows whose command is a function of the image brightness and the state."""
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 255, size=(n, 2, size, size, 3), dtype=np.uint8)
    states = rng.normal(size=(n, 7))
    bright = images.mean(axis=(1, 2, 3, 4)) / 255.0
    actions = np.zeros((n, 7))
    actions[:, 0] = 50 * (bright - 0.5) * 10
    actions[:, 2] = -50.0 * (states[:, 0] > 0)
    actions[:, 3] = 0.1 * np.sign(states[:, 1])
    actions[:, 5] = (np.arange(n) % 17 == 0).astype(float)
    episodes = np.arange(n) // 8
    card = DemosCard.model_validate(
        {
            "spec": load_spec("electrode-implantation-v1").ref,
            "expert": "synthetic",
            "episodes": int(episodes.max()) + 1,
            "steps": n,
            "seed": 0,
            "seeds": [0, 5],
            "image_size": size,
            "max_rounds": 6,
            "control": {},
            "action_names": [f"a{i}" for i in range(7)],
            "state_names": [f"s{i}" for i in range(7)],
            "outcomes": {},
            "seconds": 0.0,
        }
    )
    return DemoArrays(images, states, actions, episodes, card)


@pytest.fixture
def demos() -> DemoArrays:
    return synthetic_demos()
