"""``medvla-safety demo``'s learned step: a small learned policy end to end, through the gate.

:func:`learned_demo` generates a small ``datagen`` set, trains a ~1M-parameter Qwen2.5-VL with
chain-of-thought on it, evaluates it offline and runs it in closed loop through the verified
gate, so a newcomer sees a learned policy end to end. It writes, under ``OUT/learned/``:
``data/`` (the set), ``model/`` (the model folder), ``eval-test.json`` (+ confusion plot) and
``trials.json``. A small set trains a weaker model than the one in ``docs/learning.md``: the
point is the pipeline, and the gate keeps every mistake from executing. The steps it shares
with ``reproduce`` are in :mod:`medvla_policy.reproduce.steps`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from medvla_policy.reproduce.steps import figures_of, make_data, train_model

__all__ = ["learned_demo"]


def learned_demo(
    out: Path,
    *,
    spec: Any,
    certificate: Any,
    seed: int = 0,
    samples: int = 800,
    epochs: float = 6.0,
    trials: int = 10,
    plant: str = "sim",
    threads: int | None = None,
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Data, training, offline evaluation and closed loop in one small run.

    Args:
        out: The demo's output folder (``learned/`` is written inside).
        spec: The loaded spec (the one the certificate proves).
        certificate: The proof certificate the gate is built from.
        seed: Seeds the set, the weights and the trials.
        samples: Situations for the set.
        epochs: Training passes.
        trials: Closed-loop trials (6 rounds each).
        plant: ``sim`` or ``fake``.
        threads: torch CPU threads for the training, evaluation and trials (None: torch's
            default).
        say: Where progress lines go.

    Returns:
        The offline metrics and the closed-loop summary.

    Raises:
        ValueError: For fewer than one thread.
    """
    from medvla_policy.model.stack import prepare
    from medvla_safety.runtime.gate import Gate

    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    # the demo rendered with Mesa before: keep triton out of torch (medvla_policy.model.stack)
    prepare()
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    root = out / "learned"
    say(f"generating {samples} samples")
    data = make_data(root / "data", spec, samples=samples, seed=seed)
    say("training a ~1M-parameter Qwen2.5-VL with chain-of-thought")
    model = train_model(data, root / "model", say, epochs=epochs, lr=1e-3, seed=seed)
    gate = Gate.from_spec(spec, certificate)
    return figures_of(
        model, data, gate, root, say, spec=spec, cert=certificate, trials=trials, seed=seed,
        plant=plant,
    )  # fmt: skip
