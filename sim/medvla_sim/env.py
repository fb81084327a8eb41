"""A Gymnasium environment around :class:`medvla_sim.ImplantationPlant`.

Observations hold both microscope views and the measured state (the spec's observed variables);
actions are the spec's seven functions in the spec's order; ground truth is in ``info``. There
is no gate here: the environment executes whatever it is asked (the plant's skills still refuse
what they cannot do safely). Registered as ``medvla/ElectrodeImplantation-v1``.

Example:
    >>> import gymnasium as gym
    >>> import medvla_sim as sim
    >>> env = gym.make(sim.ENV_ID, config=sim.EpisodeConfig(width=128, height=128))
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs["state"])[:3], obs["view_1"].shape
    (['camera_ok', 'err_x_um', 'err_y_um'], (128, 128, 3))
    >>> env.close()
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from medvla_safety.runtime.loop import Observation
from medvla_sim.config import EpisodeConfig
from medvla_sim.plant import FUNCTIONS, OBSERVED, ImplantationPlant

__all__ = ["ImplantationEnv"]

_BOOLS = frozenset(name for name, kind in OBSERVED.items() if kind == "bool")


class ImplantationEnv(gym.Env[dict[str, Any], np.int64]):
    """The implantation platform as a Gymnasium environment.

    Args:
        config: The episode configuration.
        render_mode: None or ``"rgb_array"`` (both views side by side).
        clock: Clock for the plant's observation timestamps.

    Reward: +1 when INSERT passes the hole, -1 when it touches the electrode, 0 otherwise. An
    episode terminates after INSERT (either outcome) or once the E-stop is latched.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 1}  # noqa: RUF012

    def __init__(
        self,
        config: EpisodeConfig | None = None,
        render_mode: str | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.plant = ImplantationPlant(config, clock=clock)
        cfg = self.plant.config
        limit = np.float32(cfg.err_limit_um)
        image = spaces.Box(0, 255, (cfg.height, cfg.width, 3), np.uint8)
        # a fresh space per variable, so that seeding the Dict seeds each one once
        kinds: dict[str, Callable[[], spaces.Space[Any]]] = {
            "bool": lambda: spaces.Discrete(2),
            "unit": lambda: spaces.Box(np.float32(0.0), np.float32(1.0), (), np.float32),
            "error_um": lambda: spaces.Box(-limit, limit, (), np.float32),
        }
        self.observation_space = spaces.Dict(
            {
                "view_1": image,
                "view_2": image,
                "state": spaces.Dict({name: kinds[kind]() for name, kind in OBSERVED.items()}),
            }
        )
        self.action_space = spaces.Discrete(len(FUNCTIONS))
        self._last: Observation | None = None

    @staticmethod
    def function_name(action: int | np.integer[Any]) -> str:
        """The spec function of action index ``action``."""
        return FUNCTIONS[int(action)]

    def _obs(self, o: Observation) -> dict[str, Any]:
        state: dict[str, Any] = {}
        for key, value in o.measured.items():
            if key in _BOOLS:
                state[key] = int(bool(value))
            else:
                state[key] = np.asarray(value, dtype=np.float32)
        return {"view_1": o.images[0], "view_2": o.images[1], "state": state}

    def _info(self, o: Observation, **extra: object) -> dict[str, Any]:
        return {"truth": dict(o.truth or {}), "measured": dict(o.measured), **extra}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode (``options={"config": EpisodeConfig(...)}`` changes the config)."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        config = (options or {}).get("config")
        o = self.plant.reset(seed=seed, config=config)
        self._last = o
        return self._obs(o), self._info(o)

    def step(
        self, action: np.int64 | int
    ) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Execute the function ``FUNCTIONS[action]`` and observe."""
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in 0..{len(FUNCTIONS) - 1}, got {action!r}")
        name = self.function_name(action)
        result = self.plant.execute(name)
        o = self.plant.observe()
        self._last = o
        reward = 0.0
        terminated = False
        if name == "INSERT" and result.detail != "already inserted":
            terminated = True
            reward = 1.0 if result.ok else (-1.0 if o.truth and o.truth["touched"] else 0.0)
        if o.measured["estop_latched"]:
            terminated = True
        info = self._info(o, function=name, ok=result.ok, detail=result.detail)
        return self._obs(o), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        """Both views side by side (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array" or self._last is None:
            return None
        a, b = self._last.images
        gap = np.full((a.shape[0], 4, 3), 255, dtype=np.uint8)
        out: np.ndarray = np.concatenate([a, gap, b], axis=1)
        return out

    def close(self) -> None:
        """Release the plant's renderer."""
        self.plant.close()
        super().close()
