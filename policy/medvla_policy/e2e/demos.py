"""The scripted expert's demonstrations as low-level commands, saved as a ``datasets`` dataset.

Each control step, the expert takes the scripted expert's decision
(:func:`medvla_policy.scripted.decide` on the measured state and F(s_t), exactly as the
function-level expert decides) and sends the
command that realises one control step of that function's skill
(:meth:`medvla_sim.control.ContinuousPlant.command_for`); once it decides INSERT it descends to
insertion depth without deciding again, as the INSERT skill does. Episode ``i`` starts from
seed ``seed + i``, the start ``medvla-safety simulate --seed S`` gives trial ``i`` (the default
seed 1000 keeps the demonstrations' starts apart from the trials' 0..99).

Columns: ``episode``, ``seed``, ``step``, ``image_x`` and ``image_y`` (both views, resized to
``image_size``), ``state`` (the proprioceptive state, :data:`medvla_sim.control.PROPRIO_NAMES`),
``action`` (the command executed, :data:`medvla_sim.control.ACTION_NAMES`), ``function`` (the
expert's function), ``last`` (the episode's last step) and ``success`` (of the episode).
The folder's ``medvla_e2e.json`` card names the spec, the controller and the outcomes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from medvla_policy.e2e.base import INSTRUCTION, progress_bar, write_card
from medvla_safety.outputs.evidence.learning import DEMOS_FORMAT, DemosCard
from medvla_safety.runtime.gate.monitor import Controlled
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = [
    "DEMOS_KIND",
    "LowLevelExpert",
    "PlantExpert",
    "record_demos",
    "record_demos_with_progress",
    "resize_view",
]

DEMOS_KIND = DEMOS_FORMAT


def resize_view(frame: np.ndarray, size: int) -> Any:
    """A view as a ``size × size`` PIL image (box filter: each pixel averages its area)."""
    from PIL import Image

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    return img if img.size == (size, size) else img.resize((size, size), Image.Resampling.BOX)


class LowLevelExpert:
    """The scripted expert, acting at the control rate.

    Args:
        spec: The spec whose F(s_t) and constants the expert's rules read.
    """

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.inserting = False

    def reset(self) -> None:
        """Start a new episode."""
        self.inserting = False

    def act(self, plant: Any, obs: Any, state: dict[str, object]) -> tuple[str, np.ndarray]:
        """The expert's function and command for this step."""
        from medvla_policy.scripted import decide

        if self.inserting:
            return "INSERT", plant.command_for("INSERT", obs)
        shown = ProposerInput.for_state(
            state, self.spec, observation_id=obs.step, images=obs.images, instruction=INSTRUCTION
        )
        function = decide(shown, self.spec).function
        if function == "INSERT":
            self.inserting = True
        return function, plant.command_for(function, obs)


class PlantExpert:
    """The low-level scripted expert as a :class:`~medvla_policy.e2e.base.LowLevelPolicy`.

    A reference for the trials, not a policy of the images: it reads the plant it drives (the
    measured state, and the skills' own estimates), so it runs beside the baselines on the
    same starts, unshielded or shielded.

    Args:
        spec: The spec whose F(s_t) the expert's rules read.
        plant: The :class:`~medvla_sim.control.ContinuousPlant` it drives.
    """

    id = "scripted-expert-low-level"

    def __init__(self, spec: Spec, plant: Any) -> None:
        self.expert, self.spec, self.plant = LowLevelExpert(spec), spec, plant
        self.run = Controlled(spec)  # the controlled variables at their initial values

    def reset(self) -> None:
        """Start a new episode."""
        self.expert.reset()

    def act(self, observation: Any) -> np.ndarray:
        """The expert's command for the plant's current state (``observation`` is not read)."""
        obs = self.plant.observe()
        state = self.run.state_for(obs.full.measured, obs.full.timestamp)
        return self.expert.act(self.plant, obs, state)[1]

    def close(self) -> None:
        """Nothing to release."""


def record_demos(
    episodes: int,
    out: str | os.PathLike[str],
    *,
    seed: int = 1000,
    image_size: int = 112,
    max_rounds: int = 6,
    spec: Spec | str = "electrode-implantation-v1",
    plant_options: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> DemosCard:
    """Record ``episodes`` expert episodes and save them with ``save_to_disk`` under ``out``.

    Args:
        episodes: How many episodes.
        out: The folder (created; the dataset and its card go there).
        seed: Episode ``i`` starts from seed ``seed + i``.
        image_size: Side of the saved views (pixels).
        max_rounds: Time budget per episode, in decision rounds.
        spec: The spec.
        plant_options: :class:`~medvla_sim.config.EpisodeConfig` fields for the plant.
        progress: Called with (done, total) after each episode.

    Returns:
        The card written beside the dataset.
    """
    import contextlib

    import datasets

    from medvla_sim.config import EpisodeConfig
    from medvla_sim.control import ACTION_NAMES, PROPRIO_NAMES, ContinuousPlant

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if not 28 <= image_size <= 512:
        raise ValueError(f"image_size must be within 28..512 pixels, got {image_size}")
    loaded = load_spec(spec)
    columns = ("episode", "seed", "step", "image_x", "image_y", "state", "action")
    rows: dict[str, list[Any]] = {k: [] for k in (*columns, "function", "last", "success")}
    outcomes: dict[str, int] = {}
    started = time.perf_counter()
    config = EpisodeConfig(**(plant_options or {}))
    expert = LowLevelExpert(loaded)
    run = Controlled(loaded)  # the expert's run: the effects of the functions it decides
    with contextlib.closing(ContinuousPlant(config)) as plant:
        budget = max_rounds * plant.limits.steps_per_round
        max_value = int(loaded.constants["max_rounds"].value)
        for e in range(episodes):
            expert.reset()
            obs = plant.reset(seed=seed + e)
            run.restart()
            first = len(rows["episode"])
            outcome = "budget"
            for step in range(budget):
                state = run.state_for(obs.full.measured, obs.full.timestamp)
                # the budget is counted in rounds of control steps, not in decisions
                state["rounds_used"] = min(step // plant.limits.steps_per_round, max_value)
                function, command = expert.act(plant, obs, state)
                if function == "E_STOP":
                    outcome = "estop"
                    break
                report = plant.step(command)
                rows["episode"].append(e)
                rows["seed"].append(seed + e)
                rows["step"].append(step)
                rows["image_x"].append(resize_view(obs.images[0], image_size))
                rows["image_y"].append(resize_view(obs.images[1], image_size))
                rows["state"].append(obs.proprio.astype(np.float32).tolist())
                rows["action"].append(report.command.astype(np.float32).tolist())
                rows["function"].append(function)
                rows["last"].append(False)
                if function != "INSERT":
                    run.execute(function, state)
                if report.inserted:
                    outcome = "success"
                    break
                if report.touched or report.passed_beside:
                    outcome = "failed-insert"
                    break
                obs = plant.observe()
            n = len(rows["episode"]) - first
            if n:
                rows["last"][-1] = True
            rows["success"].extend([outcome == "success"] * n)
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            if progress is not None:
                progress(e + 1, episodes)
    features = datasets.Features(
        {
            "episode": datasets.Value("int32"),
            "seed": datasets.Value("int64"),
            "step": datasets.Value("int32"),
            "image_x": datasets.Image(),
            "image_y": datasets.Image(),
            "state": datasets.Sequence(datasets.Value("float32"), length=len(PROPRIO_NAMES)),
            "action": datasets.Sequence(datasets.Value("float32"), length=len(ACTION_NAMES)),
            "function": datasets.Value("string"),
            "last": datasets.Value("bool"),
            "success": datasets.Value("bool"),
        }
    )
    ds = datasets.Dataset.from_dict(rows, features=features)
    path = Path(out)
    ds.save_to_disk(str(path / "data"))
    card = _card(loaded, len(ds), outcomes, time.perf_counter() - started, plant.limits,
                 episodes=episodes, seed=seed, image_size=image_size, max_rounds=max_rounds,
                 plant_options=plant_options)  # fmt: skip
    write_card(path, card.model_dump(mode="json"))
    return card


def record_demos_with_progress(
    episodes: int, out: Path, *, disable: bool = False, **options: Any
) -> DemosCard:
    """:func:`record_demos` under a progress bar (``demos``, ``reproduce``).

    Args:
        episodes: Expert episodes to record.
        out: The demos folder.
        disable: No bar.
        **options: ``record_demos``'s other arguments (seed, image size, budget, spec).

    Returns:
        The demos folder's card.
    """
    with progress_bar(disable) as bar:
        task = bar.add_task("episodes", total=episodes, note="")
        card = record_demos(
            episodes,
            out,
            progress=lambda done, total: bar.update(task, completed=done),
            **options,
        )
    return card


def _card(
    spec: Spec,
    steps: int,
    outcomes: dict[str, int],
    seconds: float,
    limits: Any,
    *,
    episodes: int,
    seed: int,
    image_size: int,
    max_rounds: int,
    plant_options: dict[str, Any] | None,
) -> DemosCard:
    """The folder's card (:class:`~medvla_safety.outputs.evidence.learning.DemosCard`)."""
    import dataclasses

    from medvla_sim.control import ACTION_NAMES, PROPRIO_NAMES

    return DemosCard.model_validate(
        {
            "kind": DEMOS_KIND,
            "spec": spec.ref,
            "expert": (
                "scripted-expert-v1 at the control rate (medvla_policy.e2e.demos.LowLevelExpert)"
            ),
            "episodes": episodes,
            "steps": steps,
            "seed": seed,
            "seeds": [seed, seed + episodes - 1],
            "image_size": image_size,
            "max_rounds": max_rounds,
            "control": dataclasses.asdict(limits),
            "action_names": list(ACTION_NAMES),
            "state_names": list(PROPRIO_NAMES),
            "plant_options": dict(plant_options or {}),
            "outcomes": outcomes,
            "seconds": round(seconds, 2),
        }
    )


def load_demos(directory: str | os.PathLike[str]) -> tuple[Any, DemosCard]:
    """The dataset and card of a demos folder written by :func:`record_demos`.

    Raises:
        FileNotFoundError: The folder has no card.
        ArtefactError: The card is malformed or of another kind (say how to record it again).
    """
    import datasets

    from medvla_policy.e2e.base import CARD

    if not (Path(directory) / CARD).is_file():
        raise FileNotFoundError(f"{directory} has no {CARD}: it is not a {DEMOS_KIND} folder")
    card = DemosCard.load(Path(directory) / CARD)
    return datasets.load_from_disk(str(Path(directory) / "data")), card
