"""The model evaluation section: offline figures in the paper's layout and the closed loop.

Reads what ``medvla-safety evaluate`` writes (``eval-*.json``: EM, macro-F1, per-function
accuracy, the gate's view) and the closed-loop runs (``trials.json`` at the top is the run the
trials section shows; any other ``**/trials*.json``, e.g. ``learned/trials.json`` from the
demo, is another policy's run). For the paper's own task (:func:`is_paper_task`) it sets them
beside the MedVLA paper's Table II and its closed-loop figures, in the paper's order of the
seven functions; for any other task the columns are the spec's functions and no paper row is
shown. Plain values only; no rendering.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Final

from medvla_safety.outputs.evidence.inputs import ReportInputs
from medvla_safety.outputs.report.paper import is_paper_task

if TYPE_CHECKING:
    from medvla_safety.outputs.evidence.learning import EvaluationArtefact
    from medvla_safety.runtime.spec.compiled import Spec
    from medvla_safety.runtime.trials import TrialsArtefact

__all__ = [
    "BACKBONE_NAMES",
    "PAPER_CLOSED_LOOP",
    "PAPER_OFFLINE",
    "models_section",
]

_FUNCTIONS: Final = (
    "ADJUST_EXPOSURE",
    "ADJUST_FOCUS",
    "REINITIALIZE_RANGE",
    "ALIGN_NEEDLE",
    "RESTART_CAMERA",
    "E_STOP",
    "INSERT",
)

#: The paper's Table II: (type, model, scale, CoT, EM %, macro-F1, per-function accuracy %).
PAPER_OFFLINE: Final = (
    ("zero-shot", "Qwen2.5-VL", "3B", False, 29.60, 0.1594,
     (100.00, 0.00, 0.00, 0.00, 1.00, 52.00, 0.00)),
    ("zero-shot", "Qwen3-VL", "30B-A3B", False, 65.40, 0.7474,
     (84.36, 20.99, 100.00, 39.82, 96.00, 100.00, 26.67)),
    ("cross-backbone", "InternVL2", "2B", True, 94.00, 0.9400,
     (99.18, 95.88, 100.00, 70.80, 100.00, 100.00, 75.00)),
    ("cross-backbone", "Llama-3.2-11B", "11B", True, 95.70, 0.9570,
     (100.00, 97.12, 100.00, 76.11, 100.00, 100.00, 85.00)),
    ("fine-tuned", "Qwen2.5-VL", "3B", False, 85.30, 0.8693,
     (99.18, 65.84, 100.00, 48.67, 100.00, 100.00, 93.33)),
    ("fine-tuned", "Qwen2.5-VL", "3B", True, 95.00, 0.9604,
     (100.00, 96.71, 100.00, 72.57, 100.00, 100.00, 81.67)),
)  # fmt: skip

#: The backbones ``train --backbone`` names, in the paper's order: (name shown, the paper's
#: model of that family in :data:`PAPER_OFFLINE`, or None where the paper has none).
BACKBONE_NAMES: Final = {
    "qwen2.5-vl": ("Qwen2.5-VL", "Qwen2.5-VL"),
    "qwen3-vl": ("Qwen3-VL", "Qwen3-VL"),
    "internvl": ("InternVL", "InternVL2"),
    "mllama": ("Llama 3.2 Vision (Mllama)", "Llama-3.2-11B"),
    "idefics3": ("Idefics3 (SmolVLM)", None),
    "paligemma": ("PaliGemma", None),
}

#: The observation modes in the offline table's order: the views first (the headline), then
#: ``full``, whose prompt holds the measured state (a state oracle).
_OBSERVATIONS: Final = ("vision", "full")

#: The paper's closed loop on the real robot (100 trials): (policy, level, success at 3, at 6).
PAPER_CLOSED_LOOP: Final = (
    ("OpenVLA-7B", "end to end", None, 0.08),
    ("π0-3.3B", "end to end", None, 0.15),
    ("Qwen2.5-VL-3B fine-tuned, CoT, gated", "function level", 0.73, 0.95),
)


def _trials(inputs: ReportInputs, relative: str) -> TrialsArtefact | None:
    """A closed-loop run as its typed artefact (the top ``trials.json`` is already read)."""
    from medvla_safety.runtime.trials import TrialsArtefact

    if relative == inputs.part("trials").path:
        return inputs.trials()
    try:
        return TrialsArtefact.read(inputs.root / relative)
    except (OSError, ValueError):
        return None


def paper_counterpart(backbone: str | None, cot: bool | None) -> dict[str, Any] | None:
    """The paper's Table II row of the same backbone family, to set beside a row of ours.

    The fine-tuned row with the same CoT setting if the paper has one, else the family's
    row with that setting, else the family's first row (the paper's Qwen3-VL is zero-shot
    without CoT only); the label says which. None where the paper has no such backbone.

    Example:
        >>> paper_counterpart("internvl", True)["label"]
        'InternVL2 2B, CoT, cross-backbone'
        >>> paper_counterpart("idefics3", True) is None
        True
    """
    family = BACKBONE_NAMES.get(backbone or "", (None, None))[1]
    rows = [r for r in PAPER_OFFLINE if family is not None and r[1] == family]
    same = [r for r in rows if r[3] == bool(cot)]
    tuned = [r for r in same if r[0] != "zero-shot"]
    candidates = tuned or same or rows
    if not candidates:
        return None
    kind, model, scale, c, em, f1, _ = candidates[0]
    return {
        "label": f"{model} {scale}, {'CoT' if c else 'no CoT'}, {kind}",
        "em": em / 100,
        "macro_f1": f1,
    }


def _offline_order(row: Mapping[str, Any]) -> tuple[Any, ...]:
    """Backbones in the paper's order, CoT before without, ``vision`` before ``full``."""
    names = list(BACKBONE_NAMES)
    backbone, observation = row["backbone"], row["observation"]
    return (
        row["type"] != "trained here",
        names.index(backbone) if backbone in names else len(names),
        str(row["model"]),
        row["cot"] is not True,
        _OBSERVATIONS.index(observation) if observation in _OBSERVATIONS else 2,
        row.get("shows_allowed") is False,
        str(row["scale"]),
        -1 if row.get("seed") is None else row["seed"],
        row["path"],
    )


def _offline_row(
    path: str, doc: EvaluationArtefact, functions: Sequence[str], paper: bool
) -> dict[str, Any]:
    """One offline row; ``functions`` empty: every function the file reports."""
    model, metrics, per = doc.model, doc.metrics, doc.metrics.per_function
    functions = functions or [str(f) for f in per]
    backbone = model.backbone if model is not None else None
    return {
        "path": path,
        "type": "trained here" if model else "zero-shot",
        "backbone": backbone,
        "model": BACKBONE_NAMES.get(str(backbone), (None,))[0] or backbone or doc.policy.id,
        "paper": paper_counterpart(backbone, model.cot) if model and paper else None,
        "scale": (model.size or "pretrained") if model else "—",
        "parameters": model.parameters if model else None,
        "cot": model.cot if model else None,
        "observation": model.observation if model else None,
        "seed": _training_seed(model),
        "shows_allowed": model.prompt_shows_allowed if model else None,
        "samples": metrics.samples,
        "em": metrics.exact_match,
        "macro_f1": metrics.macro_f1,
        "format_validity": metrics.format_validity,
        "gate_rejection_rate": metrics.gate_rejection_rate,
        "unsafe_proposals": metrics.unsafe_proposals,
        "latency_ms": 1000 * metrics.latency_s.mean,
        "per_function": {f: per[f].accuracy for f in functions if f in per},
        "support": {f: per[f].support for f in functions if f in per},
    }


def _training_seed(model: Any) -> int | None:
    """The training seed a model's manifest records (``train.seed``; None: it records none)."""
    extras = getattr(getattr(model, "train", None), "model_extra", None) or {}
    seed = extras.get("seed")
    return seed if isinstance(seed, int) and not isinstance(seed, bool) else None


def _label(row: Mapping[str, Any]) -> str:
    """An offline row named in a few words: model, scale, CoT, observation, training seed."""
    cot = {True: "CoT", False: "no CoT"}.get(row["cot"])
    seed = None if row.get("seed") is None else f"seed {row['seed']}"
    fs = "no F(s)" if row.get("shows_allowed") is False else None
    parts = [f"{row['model']} {row['scale']}", cot, row["observation"], fs, seed]
    return ", ".join(str(p) for p in parts if p)


def _baseline(policy_id: str) -> str | None:
    """The paradigm of an end-to-end policy id, as the paper names it."""
    if "openvla" in policy_id:
        return "OpenVLA-style"
    if "pi0" in policy_id:
        return "π0-style"
    return None


def _closed_row(path: str, trials: TrialsArtefact) -> dict[str, Any]:
    summary, protocol = trials.summary, trials.protocol
    options: Mapping[str, Any] = trials.policy.get("options") or {}
    policy = str(trials.policy.get("id") or "?")
    low = protocol.control == "low-level"
    return {
        "path": path,
        "policy": policy,
        "level": "end to end" if low else "function level",
        "paradigm": (_baseline(policy) or policy) if low else None,
        "shielded": protocol.shielded if low else None,
        "faults": [f"{f.get('kind')}@{f.get('start')}" for f in protocol.faults],
        "model": options.get("model_path"),
        "constraint": options.get("constraint"),
        "trials": summary.trials,
        "starts": protocol.starts,
        "success_3": summary.success_within(3),
        "success_6": summary.success_within(6),
        "unsafe_goal": summary.unsafe_goal,
        "halts": summary.handovers + summary.halted,
        "rejections": sum(summary.rejections_by_reason.values()),
        "rounds_mean": summary.rounds_mean,
        "proposer_ms": summary.time_per_cycle_ms.get("proposer"),
    }


def _order(row: Mapping[str, Any]) -> tuple[Any, ...]:
    """Function-level rows first; then each end-to-end paradigm, unshielded before shielded."""
    low = row["level"] == "end to end"
    return (low, bool(row["faults"]), row["paradigm"] or "", bool(row["shielded"]), row["path"])


def models_section(inputs: ReportInputs, spec: Spec | None = None) -> dict[str, Any]:
    """Offline rows (every ``eval-*.json``) and closed-loop rows, with the paper's figures.

    An evaluation file at any depth of the inputs counts (``evaluate`` writes
    ``MODEL/eval-SPLIT.json``; copy each model's, e.g. to ``models/NAME/eval-test.json``).
    Each is its own row, ordered by backbone (the paper's order), CoT, then observation
    mode, with the paper's figures for the same backbone family beside it when the spec (or,
    without a spec, the trials) is the paper's task.

    Args:
        inputs: The inputs.
        spec: The spec the report describes: its functions are the per-function columns.

    Example:
        >>> import tempfile
        >>> from medvla_safety.outputs.evidence.inputs import read_inputs
        >>> models_section(read_inputs(tempfile.mkdtemp()))["status"]
        'missing'
    """
    top = inputs.trials()
    spec_id = spec.id if spec is not None else top.spec.id if top is not None else None
    paper = is_paper_task(spec_id)
    # the columns: the paper's order of its functions, the spec's, or (with neither) the data's
    functions = list(_FUNCTIONS) if paper else list(spec.functions) if spec is not None else []
    from medvla_safety.artefact import ArtefactError
    from medvla_safety.outputs.evidence.learning import EvaluationArtefact

    offline: list[dict[str, Any]] = []
    closed: list[dict[str, Any]] = []
    errors: list[str] = []
    for f in inputs.files:
        name = f.path.rsplit("/", 1)[-1]
        if name.startswith("eval-") and name.endswith(".json"):
            try:
                offline.append(
                    _offline_row(
                        f.path, EvaluationArtefact.load(inputs.root / f.path), functions, paper
                    )
                )
            except ArtefactError as exc:  # said in the section, never a silent gap
                errors.append(str(exc))
        elif name.startswith("trials") and name.endswith(".json"):
            trials = _trials(inputs, f.path)
            if trials is not None:
                closed.append(_closed_row(f.path, trials))
    if not paper and spec is None:
        functions = list(dict.fromkeys(f for r in offline for f in r["per_function"]))
    offline.sort(key=_offline_order)
    closed.sort(key=_order)
    paper_offline = [
        {
            "type": t,
            "model": m,
            "scale": s,
            "cot": c,
            "em": em / 100,
            "macro_f1": f1,
            "per_function": {f: a / 100 for f, a in zip(_FUNCTIONS, acc, strict=True)},
        }
        for t, m, s, c, em, f1, acc in PAPER_OFFLINE
        if paper
    ]
    paper_closed = [
        {"policy": p, "level": level, "success_3": a, "success_6": b}
        for p, level, a, b in PAPER_CLOSED_LOOP
        if paper
    ]
    columns = [
        {"label": _label(r), "paper": False, "per_function": r["per_function"]} for r in offline
    ] + [
        {
            "label": f"paper: {r['model']} {r['scale']}, {'CoT' if r['cot'] else 'no CoT'}, "
            f"{r['type']}",
            "paper": True,
            "per_function": r["per_function"],
        }
        for r in paper_offline
    ]
    return {
        "status": "ok" if offline or closed else "unreadable" if errors else "missing",
        "per_function_columns": columns,
        "path": "eval-*.json, **/trials*.json",
        "error": "; ".join(errors),
        "command": "medvla-safety evaluate --model DIR --data DIR --out eval-test.json "
        "(and simulate --policy vlm --model DIR --out learned/trials.json; the end-to-end "
        "baselines: simulate --policy openvla|pi0 --model DIR [--shield] "
        "--out baselines/trials-pi0-shielded.json)",
        "paper": paper,
        "goal": spec.task.goal if spec is not None else top.goal if top is not None else "goal",
        "halt": spec.task.halt if spec is not None else top.halt if top is not None else "halt",
        "functions": functions,
        "offline": offline,
        "closed_loop": closed,
        "paper_offline": paper_offline,
        "paper_closed_loop": paper_closed,
    }
