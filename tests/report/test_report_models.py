"""The model evaluation section's closed-loop table: function-level rows and the baselines."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from medvla_safety.outputs.evidence.learning import EvaluationArtefact, ModelManifest
from medvla_safety.outputs.report.content import report_content
from medvla_safety.outputs.report.render import render_html
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import TrialsArtefact

SPEC = load_spec("electrode-implantation-v1")


def trials_doc(policy: str, protocol: dict[str, Any], **summary: Any) -> dict[str, Any]:
    art = TrialsArtefact.model_validate(
        {
            "spec": SPEC.ref.to_json(),
            "policy": {"id": policy, "options": {"model_path": f"out/{policy}"}},
            "protocol": {"trials": 100, "max_rounds": 6, "seed": 0, **protocol},
            "summary": {"trials": 100, **summary},
        }
    )
    return art.model_dump(mode="json")


def write(root: Path, relative: str, doc: dict[str, Any]) -> None:
    path = root / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc), encoding="utf-8")


def test_the_baselines_stand_beside_the_function_level_rows(tmp_path: Path) -> None:
    write(tmp_path, "trials.json", trials_doc("scripted", {}, success_by_budget={"6": 1.0}))
    low = {"control": "low-level"}
    runs = {
        "pi0": ("pi0", False, 97, 0),
        "pi0-shielded": ("pi0", True, 0, 100),
        "openvla": ("openvla", False, 88, 0),
        "openvla-shielded": ("openvla", True, 0, 91),
    }
    for name, (policy, shielded, unsafe, halts) in runs.items():
        doc = trials_doc(
            policy,
            {**low, "shielded": shielded},
            unsafe_goal=unsafe,
            handovers=halts,
            success_by_budget={"3": 0.01, "6": 0.03},
        )
        write(tmp_path, f"baselines/trials-{name}.json", doc)
    faulted = trials_doc(
        "pi0",
        {**low, "shielded": True, "faults": [{"kind": "camera-failure", "start": 2}]},
        handovers=20,
    )
    write(tmp_path, "baselines/faults/trials-pi0-shielded-camera.json", faulted)
    write(tmp_path, "baselines/trials-broken.json", {"summary": "not a trials artefact"})

    models = report_content(tmp_path, spec=SPEC.id)["models"]
    rows = models["closed_loop"]
    assert [(r["paradigm"], r["shielded"], r["faults"]) for r in rows] == [
        (None, None, []),
        ("OpenVLA-style", False, []),
        ("OpenVLA-style", True, []),
        ("π0-style", False, []),
        ("π0-style", True, []),
        ("π0-style", True, ["camera-failure@2"]),
    ]  # the unreadable file is no row
    first, *baselines = rows
    assert first["level"] == "function level" and first["success_6"] == 1.0
    assert all(r["level"] == "end to end" and r["starts"] == "0–99" for r in baselines)
    by_path = {r["path"]: r for r in rows}
    assert by_path["baselines/trials-pi0.json"]["unsafe_goal"] == 97
    assert by_path["baselines/trials-pi0-shielded.json"]["halts"] == 100
    assert [(r["policy"], r["success_6"]) for r in models["paper_closed_loop"]][:2] == [
        ("OpenVLA-7B", 0.08),
        ("π0-3.3B", 0.15),
    ]

    html = render_html(report_content(tmp_path, spec=SPEC.id), SPEC)
    table = html[html.index('id="models-closed-loop"') :]
    table = table[: table.index("</table>")]
    for text in ("OpenVLA-style", "π0-style", "unshielded", "shielded", "camera-failure@2"):
        assert text in table, text
    assert table.count('class="baseline"') == 5 and "paper: OpenVLA-7B" in table


def manifest(
    backbone: str, *, cot: bool, observation: str, seed: int | None = None, fs: bool = True
) -> dict[str, Any]:
    """A trained model's ``medvla_model.json`` as ``train`` writes it."""
    return ModelManifest.model_validate(
        {
            "kind": "medvla-trained-vlm-v1",
            "prompt_version": "compact-v1",
            "observation": observation,
            "backbone": backbone,
            "model_type": backbone,
            "size": "1m",
            "parameters": 1_000_000,
            "cot": cot,
            "prompt_shows_allowed": fs,
            "spec": SPEC.ref,
            "dataset": {"path": "d", "version": "v", "config_sha256": "0" * 64, "train_rows": 9},
            "train": {
                "learning_rate": 4e-4,
                "trainer": "hf",
                "steps": 3,
                "samples_seen": 24,
                "processes": 1,
                "seconds": 1.0,
                "threads": 1,
                **({} if seed is None else {"seed": seed}),
            },
            "weights": {"model.safetensors": "1" * 64},
        }
    ).model_dump(mode="json")


def eval_doc(
    backbone: str | None,
    *,
    cot: bool = True,
    observation: str = "full",
    em: float = 0.9,
    seed: int | None = None,
    fs: bool = True,
) -> dict[str, Any]:
    """What ``evaluate`` writes (its typed artefact), with the figures the section reads."""
    model = (
        manifest(backbone, cot=cot, observation=observation, seed=seed, fs=fs) if backbone else None
    )
    per = {"INSERT": {"accuracy": em, "support": 10}, "E_STOP": {"accuracy": 1.0, "support": 3}}
    return EvaluationArtefact.model_validate(
        {
            "spec": SPEC.ref,
            "policy": {"id": "vlm" if backbone else "openai", "options": {}},
            "model": model,
            "data": {"path": "data", "split": "test", "rows": 13},
            "metrics": {
                "samples": 13,
                "exact_match": em,
                "macro_f1": em - 0.01,
                "per_function": per,
            },
        }
    ).model_dump(mode="json")


def test_each_backbone_is_its_own_offline_row_beside_the_papers(tmp_path: Path) -> None:
    placed = {
        "models/idefics3-1m/eval-test.json": eval_doc("idefics3", em=0.91),
        "models/q25-1m-nocot/eval-test.json": eval_doc("qwen2.5-vl", cot=False, em=0.92),
        "eval-test.json": eval_doc("qwen2.5-vl", em=0.93),
        "models/q25-1m-vision/eval-test.json": eval_doc("qwen2.5-vl", observation="vision", em=0.8),
        "models/internvl-1m/eval-test.json": eval_doc("internvl", em=0.94),
        "qwen3/eval-test.json": eval_doc("qwen3-vl", em=0.95),
        "zero-shot/eval-openai.json": eval_doc(None, em=0.3),
        "models/broken/eval-test.json": {"metrics": "none"},
    }
    for relative, doc in placed.items():
        write(tmp_path, relative, doc)

    models = report_content(tmp_path, spec=SPEC.id)["models"]
    rows = models["offline"]
    assert "models/broken/eval-test.json is not an evaluation" in models["error"]
    got = [(r["model"], r["cot"], r["observation"], r["em"]) for r in rows]
    assert got == [
        ("Qwen2.5-VL", True, "vision", 0.8),  # the views before the state oracle
        ("Qwen2.5-VL", True, "full", 0.93),
        ("Qwen2.5-VL", False, "full", 0.92),
        ("Qwen3-VL", True, "full", 0.95),
        ("InternVL", True, "full", 0.94),
        ("Idefics3 (SmolVLM)", True, "full", 0.91),
        ("openai", None, None, 0.3),
    ]  # the broken file is no row, and the section says why
    paper = [r["paper"] and (r["paper"]["label"], r["paper"]["em"]) for r in rows]
    assert paper == [
        ("Qwen2.5-VL 3B, CoT, fine-tuned", 0.95),
        ("Qwen2.5-VL 3B, CoT, fine-tuned", 0.95),
        ("Qwen2.5-VL 3B, no CoT, fine-tuned", 0.853),
        ("Qwen3-VL 30B-A3B, no CoT, zero-shot", 0.654),
        ("InternVL2 2B, CoT, cross-backbone", 0.94),
        None,
        None,
    ]
    assert rows[1]["per_function"] == {"E_STOP": 1.0, "INSERT": 0.93}  # the top eval-test.json

    html = render_html(report_content(tmp_path, spec=SPEC.id), SPEC)
    table = html[html.index('id="models-offline"') :]
    table = table[: table.index("</table>")]
    body = [row for row in table.split("<tr")[2:] if 'class="paper"' not in row]
    assert len(body) == 7
    for row, name in zip(
        body,
        (
            "Qwen2.5-VL",
            "Qwen2.5-VL",
            "Qwen2.5-VL",
            "Qwen3-VL",
            "InternVL",
            "Idefics3 (SmolVLM)",
            "openai",
        ),
        strict=True,
    ):
        assert f"<td>{name}</td>" in row
    assert "InternVL2 2B, CoT, cross-backbone" in body[4] and "94.0%" in body[4]
    assert "<td>—</td>" in body[5]  # no paper row for Idefics3
    assert table.count('class="paper"') == 6


def test_each_training_seed_and_the_fs_ablation_is_its_own_named_row(tmp_path: Path) -> None:
    for seed, em in ((2, 0.85), (0, 0.97), (1, 0.98)):  # reproduce --seeds 3's folders
        doc = eval_doc("qwen2.5-vl", observation="vision", em=em, seed=seed)
        write(tmp_path, f"models/vision/seed{seed}/cot/eval-test.json", doc)
    write(tmp_path, "models/q25/eval-test.json", eval_doc("qwen2.5-vl", observation="vision"))
    ablation = eval_doc("qwen2.5-vl", observation="vision", em=0.9, seed=0, fs=False)
    write(tmp_path, "models/vision/seed0/no-fs/eval-test.json", ablation)

    content = report_content(tmp_path, spec=SPEC.id)
    rows = content["models"]["offline"]
    got = [(r["seed"], r["shows_allowed"], r["em"]) for r in rows]
    assert got == [
        (None, True, 0.9),
        (0, True, 0.97),
        (1, True, 0.98),
        (2, True, 0.85),
        (0, False, 0.9),  # the F(s)-removed ablation after the rows it ablates
    ]
    labels = [c["label"] for c in content["models"]["per_function_columns"] if not c["paper"]]
    assert labels == [
        "Qwen2.5-VL 1m, CoT, vision",  # a manifest without a seed says none
        "Qwen2.5-VL 1m, CoT, vision, seed 0",
        "Qwen2.5-VL 1m, CoT, vision, seed 1",
        "Qwen2.5-VL 1m, CoT, vision, seed 2",
        "Qwen2.5-VL 1m, CoT, vision, no F(s), seed 0",
    ]
    html = render_html(content, SPEC)
    table = html[html.index('id="models-offline"') :]
    table = table[: table.index("</table>")]
    for seed, shown in ((0, "97.0%"), (1, "98.0%"), (2, "85.0%")):
        row = next(r for r in table.split("<tr")[2:] if f"seed {seed}<" in r)
        assert f"<td>1m, seed {seed}</td>" in row and shown in row
    assert table.count("<td>vision, no F(s)</td>") == 1


def test_an_old_or_forged_evaluation_is_refused_with_the_command_that_rewrites_it(
    tmp_path: Path,
) -> None:
    old = eval_doc("qwen2.5-vl")
    for key in ("format", "spec"):  # what evaluate wrote before medvla-evaluation/1
        del old[key]
    write(tmp_path, "old/eval-test.json", old)
    forged = eval_doc("internvl")
    forged["metrics"]["exact_match"] = 1.7  # no share is above one
    write(tmp_path, "forged/eval-test.json", forged)

    models = report_content(tmp_path, spec=SPEC.id)["models"]
    assert models["status"] == "unreadable" and models["offline"] == []
    error = models["error"]
    assert "old/eval-test.json is not an evaluation (medvla-evaluation/1)" in error
    assert "forged/eval-test.json" in error and "metrics.exact_match" in error
    assert error.count("regenerate it with 'medvla-safety evaluate") == 2
    html = render_html(report_content(tmp_path, spec=SPEC.id), SPEC)
    assert "metrics.exact_match" in html  # the reader says it in the report, not a traceback
