from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from medvla_policy.e2e.train import DemoArrays
from medvla_sim.control import ControlObservation
from tests.policy.e2e.conftest import synthetic_demos


@pytest.fixture(scope="module")
def vla_demos() -> DemoArrays:
    return synthetic_demos(n=16, size=56)


@pytest.mark.slow
def test_a_few_steps_lower_the_loss_and_decoding_stays_in_the_bins(
    vla_demos: DemoArrays, tmp_path: Path
) -> None:
    from medvla_policy.e2e.openvla import OpenVLAStyle

    torch.manual_seed(0)
    model = OpenVLAStyle.from_demos(vla_demos, seed=0)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    rows = np.arange(8)
    with torch.no_grad():
        before = float(model.loss(rows))
    for _ in range(15):
        loss = model.loss(rows)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(model.loss(rows))
    assert after < 0.7 * before
    model.save(tmp_path)
    policy = OpenVLAStyle.load(tmp_path)
    views = (vla_demos.images[0, 0], vla_demos.images[0, 1])
    obs = ControlObservation(views, vla_demos.states[0], 0)
    a = policy.act(obs)
    assert a.shape == (7,)
    assert np.all(a >= policy.bins.low) and np.all(a <= policy.bins.high)
    # the decoded command is a bin centre of every dimension: only bin tokens were decoded
    assert np.allclose(policy.bins.decode(policy.bins.encode(a)), a)
