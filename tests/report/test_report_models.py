"""The model evaluation section's closed-loop table: function-level rows and the baselines."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from medvla_safety.report.content import report_content
from medvla_safety.report.render import render_html
from medvla_safety.spec import load_spec
from medvla_safety.trials import TrialsArtefact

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
            unsafe_insertions=unsafe,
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
    assert by_path["baselines/trials-pi0.json"]["unsafe_insertions"] == 97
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
