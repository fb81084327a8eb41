"""Training either baseline on the demonstrations: one seeded loop, a progress bar, a checkpoint.

Both paradigms implement :class:`Trainable` (a loss on a batch of demonstration rows, and
saving); :func:`train_baseline` fits the demonstrations' statistics, runs AdamW with a linear
warm-up and cosine decay over ``steps`` (stopping early at ``max_seconds``), and writes the
checkpoint folder with its card (kind, spec, demos, steps done, the loss curve, wall time).

Example (a few steps of the π0-style policy on a demos folder)::

    train_baseline("pi0", "out/demos", "out/pi0", steps=20)
"""

from __future__ import annotations

import math
import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from medvla_policy.e2e.base import progress_bar, write_card
from medvla_safety.outputs.evidence.learning import DemosCard

__all__ = [
    "KINDS",
    "DemoArrays",
    "Trainable",
    "demo_arrays",
    "train_baseline",
    "train_baseline_with_progress",
]

#: The baselines by their command-line name: (module, class).
KINDS = {
    "openvla": ("medvla_policy.e2e.openvla", "OpenVLAStyle"),
    "pi0": ("medvla_policy.e2e.pi0", "Pi0Style"),
}


@dataclass(frozen=True)
class DemoArrays:
    """The demonstrations as arrays (rows in episode order).

    Attributes:
        images: ``N × 2 × S × S × 3`` uint8 (both views).
        states: ``N × 7`` proprioceptive states.
        actions: ``N × 7`` commands.
        episodes: ``N`` episode indices.
        card: The demos folder's card.
    """

    images: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray
    card: DemosCard

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def chunks(self, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """``N × H × 7`` action chunks (zero commands past an episode's end) and their mask."""
        n, d = self.actions.shape
        out = np.zeros((n, horizon, d), dtype=np.float64)
        mask = np.zeros((n, horizon), dtype=bool)
        for k in range(horizon):
            idx = np.arange(n) + k
            ok = idx < n
            same = np.zeros(n, dtype=bool)
            same[ok] = self.episodes[idx[ok]] == self.episodes[ok]
            out[same, k] = self.actions[idx[same]]
            mask[same, k] = True
        return out, mask


def demo_arrays(directory: str | os.PathLike[str]) -> DemoArrays:
    """Read a demos folder (:func:`medvla_policy.e2e.demos.record_demos`) into arrays."""
    from medvla_policy.e2e.demos import load_demos

    ds, card = load_demos(directory)
    if len(ds) == 0:
        raise ValueError(f"{directory} holds no demonstration steps")
    images = np.stack(
        [
            np.stack(
                [np.asarray(r["image_x"].convert("RGB")), np.asarray(r["image_y"].convert("RGB"))]
            )
            for r in ds
        ]
    ).astype(np.uint8)
    return DemoArrays(
        images,
        np.asarray(ds["state"], dtype=np.float64),
        np.asarray(ds["action"], dtype=np.float64),
        np.asarray(ds["episode"], dtype=np.int64),
        card,
    )


class Trainable(Protocol):
    """A baseline being trained."""

    def parameters(self) -> Any:
        """The torch parameters to optimise."""
        ...

    def loss(self, rows: np.ndarray) -> Any:
        """The training loss (a torch scalar) on the demonstration rows ``rows``."""
        ...

    def save(self, directory: Path) -> None:
        """Write the weights and everything :meth:`load` needs."""
        ...

    def restore(self, directory: Path) -> None:
        """Take the weights :meth:`save` wrote (to resume training)."""
        ...


#: The trainer's state beside a checkpoint (optimizer, batch order, RNG), for ``resume``.
TRAINER_STATE = "trainer.pt"


def _lr(step: int, total: int, peak: float, warmup: int) -> float:
    if step < warmup:
        return peak * (step + 1) / warmup
    frac = (step - warmup) / max(1, total - warmup)
    return peak * 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0)))


def train_baseline(
    kind: str,
    demos: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    steps: int = 2000,
    max_seconds: float | None = None,
    batch_size: int = 16,
    lr: float | None = None,
    seed: int = 0,
    threads: int = 1,
    progress: Callable[[int, int, float], None] | None = None,
    options: dict[str, Any] | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """Train the ``kind`` baseline (``openvla`` or ``pi0``) on ``demos`` and save it to ``out``.

    Args:
        kind: ``openvla`` or ``pi0``.
        demos: A demos folder.
        out: The checkpoint folder (created).
        steps: Optimiser steps (the cosine schedule's length).
        max_seconds: Stop earlier when this much wall time has passed.
        batch_size: Rows per step.
        lr: Peak learning rate (default: the kind's).
        seed: Seeds torch, numpy and the batch order.
        threads: torch threads (1 on a shared machine).
        progress: Called with (step, steps, loss) after each step.
        options: The kind's model options (sizes, horizon).
        resume: Continue the run whose checkpoint is in ``out`` (stopped by ``max_seconds``)
            on the same schedule: weights, optimizer, batch order and RNG state are restored,
            and this call's ``max_seconds`` bounds this chunk alone. The run's kind, demos,
            steps, batch size, learning rate, seed and options must be the checkpoint's.

    Returns:
        The checkpoint's card.

    Raises:
        ValueError: For an unknown kind, bad sizes, or a checkpoint that cannot be resumed
            with these arguments.
    """
    import importlib

    from medvla_policy.model.stack import import_model_stack

    if kind not in KINDS:
        raise ValueError(f"unknown baseline {kind!r}; choose one of {', '.join(KINDS)}")
    if steps < 1 or batch_size < 1:
        raise ValueError("steps and batch_size must be at least 1")
    torch, _ = import_model_stack(f"the {kind} baseline")
    torch.set_num_threads(max(1, threads))
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    data = demo_arrays(demos)
    module, name = KINDS[kind]
    cls = getattr(importlib.import_module(module), name)
    model: Trainable = cls.from_demos(data, seed=seed, **(options or {}))
    peak = lr if lr is not None else float(cls.default_lr)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=peak, weight_decay=0.01)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(data))
    cursor = 0
    history: list[tuple[int, float]] = []
    path = Path(out)
    run = {"kind": kind, "demos": str(demos), "steps": steps, "batch_size": batch_size}
    run.update(peak_lr=peak, seed=seed, options=dict(options or {}))
    first, earlier, chunks = 0, 0.0, 1
    if resume:
        history, earlier, chunks, order, cursor, first = _restore(path, run, model, opt, rng, torch)
    started = time.perf_counter()
    order, cursor, done = _steps(
        model, opt, params, torch, rng, order, cursor, history,
        first=first, steps=steps, batch_size=batch_size, peak=peak, n=len(data),
        progress=progress, max_seconds=max_seconds, started=started,
    )  # fmt: skip
    seconds = time.perf_counter() - started + earlier
    _save_checkpoint(path, model, torch, opt, order, cursor, done, rng, history)
    tail = [v for _, v in history[-max(1, len(history) // 10) :]]
    card = {
        "kind": f"medvla-e2e-{kind}",
        "policy": cls.policy_id,
        "spec": data.card.spec.to_json(),
        "demos": {
            "path": str(demos),
            "episodes": data.card.episodes,
            "steps": len(data),
            "seeds": list(data.card.seeds),
        },
        "image_size": int(data.images.shape[2]),
        "control": data.card.control,
        "training": {
            "steps_planned": steps,
            "steps_done": done,
            "stopped_early": done < steps,
            "batch_size": batch_size,
            "peak_lr": peak,
            "seed": seed,
            "threads": threads,
            "seconds": round(seconds, 2),
            "samples_seen": done * batch_size,
            "epochs": round(done * batch_size / len(data), 2),
            "loss_first": history[0][1],
            "loss_last_tenth_mean": float(np.mean(tail)),
            "loss_curve": history[:: max(1, len(history) // 200)],
            "chunks": chunks,
        },
        "run": run,
        "options": dict(options or {}),
        "parameters": int(sum(p.numel() for p in model.parameters())),
    }
    write_card(path, card)
    return card


def train_baseline_with_progress(
    kind: str, demos: Path, out: Path, *, steps: int, disable: bool = False, **options: Any
) -> dict[str, Any]:
    """:func:`train_baseline` under a progress bar with the loss.

    Used by ``train-baseline`` and ``reproduce``.

    Args:
        kind: ``openvla`` or ``pi0``.
        demos: A demos folder.
        out: The checkpoint folder.
        steps: Optimiser steps.
        disable: No bar.
        **options: ``train_baseline``'s other arguments (time cap, batch size, LR, seed,
            threads, resume).

    Returns:
        The checkpoint's card.
    """
    with progress_bar(disable) as bar:
        task = bar.add_task(f"training {kind}", total=steps, note="")

        def progress(done: int, total: int, loss: float) -> None:
            bar.update(task, completed=done, note=f"loss {loss:.4f}")

        card: dict[str, Any] = train_baseline(
            kind, demos, out, steps=steps, progress=progress, **options
        )
    return card


def _steps(
    model: Trainable,
    opt: Any,
    params: list[Any],
    torch: Any,
    rng: np.random.Generator,
    order: Any,
    cursor: int,
    history: list[tuple[int, float]],
    *,
    first: int,
    steps: int,
    batch_size: int,
    peak: float,
    n: int,
    progress: Callable[[int, int, float], None] | None,
    max_seconds: float | None,
    started: float,
) -> tuple[Any, int, int]:
    """The optimiser steps from ``first`` (cosine schedule, warm-up); (order, cursor, done)."""
    warmup = max(1, steps // 20)
    done = first
    for step in range(first, steps):
        if cursor + batch_size > len(order):
            order, cursor = rng.permutation(n), 0
        rows = order[cursor : cursor + batch_size]
        cursor += batch_size
        for group in opt.param_groups:
            group["lr"] = _lr(step, steps, peak, warmup)
        loss = model.loss(rows)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        value = float(loss.detach())
        history.append((step, value))
        done = step + 1
        if progress is not None:
            progress(done, steps, value)
        if max_seconds is not None and time.perf_counter() - started > max_seconds:
            break
    return order, cursor, done


def _save_checkpoint(
    path: Path,
    model: Trainable,
    torch: Any,
    opt: Any,
    order: Any,
    cursor: int,
    done: int,
    rng: np.random.Generator,
    history: list[tuple[int, float]],
) -> None:
    """The weights and the trainer's state (optimizer, batch order, RNGs), for a resume."""
    path.mkdir(parents=True, exist_ok=True)
    model.save(path)
    torch.save(
        {
            "optimizer": opt.state_dict(),
            "order": torch.as_tensor(order),
            "cursor": cursor,
            "step": done,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": rng.bit_generator.state,
            "history": history,
        },
        path / TRAINER_STATE,
    )


def _restore(
    path: Path,
    run: dict[str, Any],
    model: Trainable,
    opt: Any,
    rng: np.random.Generator,
    torch: Any,
) -> tuple[list[tuple[int, float]], float, int, Any, int, int]:
    """Resume the checkpoint in ``path``: weights, optimizer, batch order, RNG state restored.

    Returns (history, seconds so far, this chunk's number, order, cursor, first step).
    """
    state, previous = _resume_state(path, run)
    history = [(int(a), float(b)) for a, b in state["history"]]
    earlier, chunks = float(previous["training"]["seconds"]), previous["training"]["chunks"] + 1
    model.restore(path)
    opt.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    rng.bit_generator.state = state["numpy_rng"]
    return (
        history,
        earlier,
        chunks,
        state["order"].numpy(),
        int(state["cursor"]),
        int(state["step"]),
    )


def _resume_state(path: Path, run: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """The trainer state and the card of the run checkpointed in ``path``."""
    import torch

    from medvla_policy.e2e.base import CARD, read_card

    if not (path / CARD).is_file() or not (path / TRAINER_STATE).is_file():
        raise ValueError(f"{path} holds no resumable checkpoint (no {CARD} and {TRAINER_STATE})")
    card = read_card(path, f"medvla-e2e-{run['kind']}")
    saved = card.get("run") or {}
    differ = sorted(k for k in run if saved.get(k) != run[k])
    if differ:
        raise ValueError(
            f"cannot resume {path}: {', '.join(differ)} differ from the checkpoint's "
            f"({', '.join(f'{k}={saved.get(k)!r}' for k in differ)})"
        )
    t = card["training"]
    if not t["stopped_early"]:
        raise ValueError(f"{path} finished its {t['steps_planned']} steps: nothing to resume")
    return torch.load(path / TRAINER_STATE, weights_only=True), card


def load_policy(kind: str, directory: str | os.PathLike[str], **options: Any) -> Any:
    """Load a trained baseline from its checkpoint folder as a low-level policy."""
    import importlib

    if kind not in KINDS:
        raise ValueError(f"unknown baseline {kind!r}; choose one of {', '.join(KINDS)}")
    module, name = KINDS[kind]
    return getattr(importlib.import_module(module), name).load(Path(directory), **options)
