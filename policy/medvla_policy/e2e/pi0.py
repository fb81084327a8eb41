"""The π0-style baseline: flow matching of an action chunk, from both views and the state.

After Black et al., "π0: A Vision-Language-Action Flow Model for General Robot Control"
(2024), at a size this machine can train:

* **Prefix.** A small convolutional encoder, shared by both views, turns each view into
  ``4 × 4`` tokens (plus a learned view embedding); an MLP turns the normalised proprioceptive
  state into one more token. (π0's prefix is a 3B PaliGemma; here a small encoder stands in,
  as the issue allows.)
* **Action expert.** A chunk of ``H`` (default 10) normalised commands, each embedded with
  the flow time (sinusoidal embedding, then an MLP, as π0 fuses action and time), attends to
  the prefix and to itself; the prefix never attends to the actions (π0's blockwise mask).
* **Loss.** Rectified flow in openpi's convention: ``x_t = t·ε + (1 − t)·A`` with
  ``ε ~ N(0, I)``, the network regresses ``u = ε − A`` (mean squared error), and
  ``t = 0.001 + 0.999 · Beta(1.5, 1)`` emphasises the noisier times.
* **Inference.** :func:`euler_sample`: from ``x_1 = ε``, 10 Euler steps of ``dt = −0.1``;
  the first ``replan`` commands of the chunk are executed before the next inference.

Example:
    >>> import torch
    >>> v = lambda x, t: -torch.ones_like(x)  # the flow of ε − A = 1: A = ε - 1
    >>> x = euler_sample(v, torch.zeros(3), steps=10)
    >>> [round(float(a), 4) for a in x]
    [1.0, 1.0, 1.0]
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from medvla_policy.e2e.actions import Normalizer
from medvla_policy.model.stack import import_model_stack

__all__ = ["Pi0Style", "beta_times", "euler_sample"]

torch, _ = import_model_stack("the π0-style baseline")
nn = torch.nn


def euler_sample(velocity: Callable[[Any, float], Any], noise: Any, *, steps: int = 10) -> Any:
    """Integrate the learned flow from noise (``t = 1``) to data (``t = 0``) in Euler steps."""
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    x = noise
    dt = -1.0 / steps
    for k in range(steps):
        t = 1.0 + k * dt
        x = x + dt * velocity(x, t)
    return x


def beta_times(n: int, generator: Any = None) -> Any:
    """``n`` flow times ``0.001 + 0.999 · Beta(1.5, 1)`` (openpi's time distribution)."""
    # Beta(a, 1) is U^(1/a): no scipy needed, and it follows the torch generator.
    u = torch.rand(n, generator=generator)
    return 0.001 + 0.999 * u.pow(1.0 / 1.5)


def _time_embedding(t: Any, dim: int) -> Any:
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, dtype=torch.float32) / half)
    args = t[:, None].float() * 1000.0 * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


class _Net(nn.Module):  # type: ignore[misc,name-defined]
    def __init__(self, d_state: int, d_action: int, horizon: int, width: int, layers: int) -> None:
        super().__init__()
        self.horizon, self.width = horizon, width
        c = width // 4
        self.stem = nn.Sequential(
            nn.Conv2d(3, c, 5, stride=2, padding=2),
            nn.GELU(),
            nn.Conv2d(c, 2 * c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(2 * c, width, 3, stride=2, padding=1),
            nn.GELU(),
            nn.AdaptiveAvgPool2d(4),
        )
        self.view = nn.Parameter(torch.zeros(2, 1, width))
        self.state = nn.Sequential(nn.Linear(d_state, width), nn.GELU(), nn.Linear(width, width))
        self.action_in = nn.Linear(d_action, width)
        self.fuse = nn.Sequential(nn.Linear(2 * width, width), nn.SiLU(), nn.Linear(width, width))
        self.pos = nn.Parameter(torch.zeros(1, horizon, width))
        layer = nn.TransformerEncoderLayer(
            width, 4, 2 * width, dropout=0.0, batch_first=True, norm_first=True
        )
        self.blocks = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(width, d_action)

    def prefix(self, images: Any, state: Any) -> Any:
        b = images.shape[0]
        x = images.flatten(0, 1).permute(0, 3, 1, 2).float() / 127.5 - 1.0
        f = self.stem(x).flatten(2).transpose(1, 2)  # (2B, 16, W)
        f = f.reshape(b, 2, -1, self.width) + self.view[None]
        return torch.cat([f.flatten(1, 2), self.state(state.float())[:, None]], dim=1)

    def velocity(self, prefix: Any, x_t: Any, t: Any) -> Any:
        b, n = prefix.shape[0], prefix.shape[1]
        temb = _time_embedding(t, self.width)[:, None].expand(b, self.horizon, self.width)
        a = self.fuse(torch.cat([self.action_in(x_t.float()), temb], dim=-1)) + self.pos
        seq = torch.cat([prefix, a], dim=1)
        total = n + self.horizon
        mask = torch.zeros(total, total, dtype=torch.bool)
        mask[:n, n:] = True  # the prefix does not attend to the actions
        h = self.blocks(seq, mask=mask)
        return self.out(h[:, n:])


class Pi0Style:
    """The π0-style low-level policy (``pi0-style-v1``), trainable and runnable.

    Build it with :meth:`from_demos` (training) or :meth:`load` (a checkpoint).

    Attributes:
        id: ``pi0-style-v1``.
    """

    id = "pi0-style-v1"
    policy_id = "pi0-style-v1"
    default_lr = 3e-4

    def __init__(
        self,
        net: Any,
        state_norm: Normalizer,
        action_norm: Normalizer,
        *,
        horizon: int,
        image_size: int,
        config: dict[str, Any],
        data: Any = None,
        replan: int = 5,
        flow_steps: int = 10,
        seed: int = 0,
    ) -> None:
        self.net = net
        self.state_norm, self.action_norm = state_norm, action_norm
        self.horizon, self.image_size = horizon, image_size
        self.config = config
        self.replan = max(1, min(replan, horizon))
        self.flow_steps = flow_steps
        self.seed = seed
        self._data = data
        self._queue: list[np.ndarray] = []
        self._gen = torch.Generator().manual_seed(seed)
        if data is not None:
            chunks, mask = data.chunks(horizon)
            self._chunks = torch.as_tensor(action_norm.forward(chunks), dtype=torch.float32)
            self._mask = torch.as_tensor(mask, dtype=torch.float32)
            self._states = torch.as_tensor(state_norm.forward(data.states), dtype=torch.float32)
            self._images = torch.as_tensor(data.images)

    @classmethod
    def from_demos(
        cls, data: Any, *, seed: int = 0, horizon: int = 10, width: int = 64, layers: int = 2
    ) -> Pi0Style:
        """A fresh policy fitted to the demonstrations' statistics."""
        torch.manual_seed(seed)
        config = {"horizon": horizon, "width": width, "layers": layers}
        net = _Net(data.states.shape[1], data.actions.shape[1], horizon, width, layers)
        return cls(
            net,
            Normalizer.fit(data.states),
            Normalizer.fit(data.actions),
            horizon=horizon,
            image_size=int(data.images.shape[2]),
            config=config,
            data=data,
            seed=seed,
        )

    def parameters(self) -> Any:
        """The network's parameters."""
        return self.net.parameters()

    def loss(self, rows: np.ndarray) -> Any:
        """The rectified-flow loss on demonstration rows ``rows``."""
        idx = torch.as_tensor(rows, dtype=torch.long)
        a = self._chunks[idx]
        prefix = self.net.prefix(self._images[idx], self._states[idx])
        noise = torch.randn(a.shape)
        t = beta_times(a.shape[0])
        x_t = t[:, None, None] * noise + (1.0 - t[:, None, None]) * a
        v = self.net.velocity(prefix, x_t, t)
        err = ((v - (noise - a)) ** 2).mean(-1) * self._mask[idx]
        return err.sum() / self._mask[idx].sum().clamp(min=1.0)

    def save(self, directory: Path) -> None:
        """Write ``model.pt`` and ``pi0.json``."""
        torch.save(self.net.state_dict(), directory / "model.pt")
        meta = {
            "config": self.config,
            "state_norm": self.state_norm.to_json(),
            "action_norm": self.action_norm.to_json(),
            "image_size": self.image_size,
            "d_state": len(self.state_norm.mean),
            "d_action": len(self.action_norm.mean),
        }
        (directory / "pi0.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")

    def restore(self, directory: Path) -> None:
        """Take the weights of a checkpoint written by :meth:`save` (to resume training)."""
        self.net.load_state_dict(torch.load(directory / "model.pt", weights_only=True))

    @classmethod
    def load(
        cls, directory: Path, *, replan: int = 5, flow_steps: int = 10, seed: int = 0
    ) -> Pi0Style:
        """Load a checkpoint written by :meth:`save`."""
        meta = json.loads((directory / "pi0.json").read_text(encoding="utf-8"))
        c = meta["config"]
        net = _Net(meta["d_state"], meta["d_action"], c["horizon"], c["width"], c["layers"])
        net.load_state_dict(torch.load(directory / "model.pt", weights_only=True))
        net.eval()
        return cls(
            net,
            Normalizer.from_json(meta["state_norm"]),
            Normalizer.from_json(meta["action_norm"]),
            horizon=c["horizon"],
            image_size=meta["image_size"],
            config=c,
            replan=replan,
            flow_steps=flow_steps,
            seed=seed,
        )

    # -- the low-level policy -----------------------------------------------------------------

    def reset(self) -> None:
        """Drop the queued commands of the last chunk."""
        self._queue = []

    def chunk(self, images: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Sample one chunk of ``H`` commands for one observation (``2×S×S×3``, ``7``)."""
        with torch.no_grad():
            img = torch.as_tensor(images[None])
            st = torch.as_tensor(self.state_norm.forward(state)[None], dtype=torch.float32)
            prefix = self.net.prefix(img, st)
            noise = torch.randn((1, self.horizon, len(self.action_norm.mean)), generator=self._gen)

            def velocity(x: Any, t: float) -> Any:
                return self.net.velocity(prefix, x, torch.full((1,), t))

            x = euler_sample(velocity, noise, steps=self.flow_steps)
        return self.action_norm.inverse(x[0].numpy())

    def act(self, observation: Any) -> np.ndarray:
        """The next command: from the queued chunk, or a new chunk every ``replan`` steps."""
        if not self._queue:
            from medvla_policy.e2e.demos import resize_view

            views = np.stack(
                [np.asarray(resize_view(v, self.image_size)) for v in observation.images]
            )
            chunk = self.chunk(views, np.asarray(observation.proprio, dtype=np.float64))
            self._queue = list(chunk[: self.replan])
        return self._queue.pop(0)

    def close(self) -> None:
        """Nothing to release."""
