from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from medvla_policy.e2e.pi0 import Pi0Style, beta_times, euler_sample
from medvla_policy.e2e.train import DemoArrays
from medvla_sim.control import ControlObservation


def gaussian_flow(mu: float, sigma: float):  # type: ignore[no-untyped-def]
    """The exact rectified-flow velocity E[ε − A | x_t] from N(0, 1) noise to N(mu, sigma²)."""

    def v(x: torch.Tensor, t: float) -> torch.Tensor:
        var = t * t + (1 - t) ** 2 * sigma**2
        return -mu + (t - (1 - t) * sigma**2) / var * (x - (1 - t) * mu)

    return v


def test_the_sampler_reproduces_a_known_1d_distribution() -> None:
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(20_000, generator=g)
    flow = gaussian_flow(3.0, 0.5)
    fine = euler_sample(flow, noise, steps=200)
    assert abs(float(fine.mean()) - 3.0) < 0.02 and abs(float(fine.std()) - 0.5) < 0.01
    # the 10 steps used at inference land within Euler's error, and more steps do better
    ten = euler_sample(flow, noise, steps=10)
    assert abs(float(ten.mean()) - 3.0) < 0.02 and abs(float(ten.std()) - 0.5) < 0.1
    one = euler_sample(flow, noise, steps=1)
    errs = [abs(float(x.std()) - 0.5) for x in (one, ten, fine)]
    assert errs == sorted(errs, reverse=True)


def test_flow_times_follow_beta_1_5_1() -> None:
    t = beta_times(50_000, torch.Generator().manual_seed(0))
    assert float(t.min()) >= 0.001 and float(t.max()) <= 1.0
    # Beta(1.5, 1): mean 0.6, and more mass near t = 1 (the noisy end) than near 0
    assert abs(float(t.mean()) - (0.001 + 0.999 * 0.6)) < 0.01
    assert float((t > 0.9).float().mean()) > float((t < 0.1).float().mean())


def test_a_few_training_steps_lower_the_loss(demos: DemoArrays) -> None:
    torch.manual_seed(0)
    model = Pi0Style.from_demos(demos, seed=0, horizon=4, width=32, layers=1)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    rows = np.arange(len(demos))
    torch.manual_seed(1)
    with torch.no_grad():
        before = float(np.mean([float(model.loss(rows)) for _ in range(5)]))
    for _ in range(40):
        loss = model.loss(rows)
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.manual_seed(1)
    with torch.no_grad():
        after = float(np.mean([float(model.loss(rows)) for _ in range(5)]))
    assert after < 0.8 * before


def test_save_load_and_act_in_chunks(demos: DemoArrays, tmp_path: Path) -> None:
    model = Pi0Style.from_demos(demos, seed=0, horizon=4, width=32, layers=1)
    model.save(tmp_path)
    policy = Pi0Style.load(tmp_path, replan=2)
    obs = ControlObservation((demos.images[0, 0], demos.images[0, 1]), demos.states[0], 0)
    a = [policy.act(obs) for _ in range(3)]
    assert all(x.shape == (7,) and np.all(np.isfinite(x)) for x in a)
    assert len(policy._queue) == 1  # two per chunk: the third command opened a second chunk
    policy.reset()
    assert policy._queue == []
