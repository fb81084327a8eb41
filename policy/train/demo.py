"""The learned part of ``medvla-safety demo``: a small set, a small model, through the gate.

:func:`learned_demo` generates a small ``datagen`` set, trains a ~1M-parameter Qwen2.5-VL with
chain-of-thought on it, evaluates it offline and runs it in closed loop through the verified
gate, so a newcomer sees a learned policy end to end. It writes, under ``OUT/learned/``:
``data/`` (the set), ``model/`` (the model folder), ``eval-test.json`` (+ confusion plot) and
``trials.json``. A small set trains a weaker model than the one in ``docs/learning.md``: the
point is the pipeline, and the gate keeps every mistake from executing.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["learned_demo"]


def learned_demo(
    out: Path,
    *,
    spec: Any,
    certificate: Any,
    seed: int = 0,
    samples: int = 600,
    epochs: float = 3.0,
    trials: int = 10,
    plant: str = "sim",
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
        say: Where progress lines go.

    Returns:
        The offline metrics and the closed-loop summary.
    """
    from medvla_safety.executor import LocalExecutor
    from medvla_safety.gate import Gate
    from medvla_safety.plugins import create_proposer, plant_factory
    from medvla_safety.trials import default_gate, run_trials
    from policy.data.pipeline import DatagenConfig, generate
    from policy.evaluate import evaluation_report
    from policy.train.run import TrainConfig, _load_split, train

    root = out / "learned"
    data = root / "data"
    say(f"generating {samples} samples")
    generate(
        DatagenConfig(spec=spec.id, samples=samples, out=str(data), seed=seed, image_size=64),
        executor=LocalExecutor(2),
        overwrite=True,
    )
    say("training a ~1M-parameter Qwen2.5-VL with chain-of-thought")
    result = train(
        TrainConfig(data=str(data), out=str(root / "model"), epochs=epochs, lr=5e-4, seed=seed),
        overwrite=True,
        progress=False,
    )
    t = result.manifest["train"]
    say(f"  {t['steps']} steps in {t['seconds']:.0f} s, loss {t['first_loss']:.2f} -> "
        f"{t['final_loss']:.2f}")  # fmt: skip
    model = result.path
    gate = Gate.from_spec(spec, certificate)
    proposer = create_proposer("vlm", model_path=str(model), constraint="off", device="cpu")
    evaluation = evaluation_report(
        proposer,
        _load_split(data, "test"),
        gate,
        policy={"id": "vlm", "options": {"model_path": str(model), "constraint": "off"}},
        data={"path": str(data), "split": "test"},
        model=model,
        out=root / "eval-test.json",
    )
    m = evaluation["metrics"]
    rejected, unsafe = m["gate_rejection_rate"], m["unsafe_proposals"]
    say(f"  offline: EM {m['exact_match']:.1%}, macro-F1 {m['macro_f1']:.3f}, gate would "
        f"reject {rejected:.1%}, unsafe INSERT proposals {unsafe}")  # fmt: skip
    factory = plant_factory(plant, {})
    options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
    report = run_trials(
        spec,
        make_plant=lambda: factory(()),
        make_proposer=lambda: create_proposer("vlm", **options),
        make_gate=default_gate(spec, certificate, None),
        trials=trials,
        max_rounds=6,
        seed=seed,
        policy={"id": "vlm-v1", "options": options},
        protocol={"plant": plant, "plant_options": {}, "faults": []},
    )
    data_json = report.to_json()
    (root / "trials.json").write_text(json.dumps(data_json, indent=2, default=str) + "\n")
    s = data_json["summary"]
    at3, rejections = s["success_by_budget"].get("3", 0.0), sum(s["rejections_by_reason"].values())
    say(f"  closed loop, {trials} trials: success {s['success_rate']:.0%} at 6 rounds, "
        f"{at3:.0%} at 3; unsafe insertions {s['unsafe_insertions']}; gate rejections "
        f"{rejections}")  # fmt: skip
    return {"offline": m, "closed_loop": s}
