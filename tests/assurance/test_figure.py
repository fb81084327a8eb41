"""The figures: GSN shapes, red for what is not supported, every node of the case drawn."""

from __future__ import annotations

import base64
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from medvla_safety.outputs.assurance import build_case
from medvla_safety.outputs.assurance.figure import COLOURS, data_uri, overview_svg, strategy_svg
from medvla_safety.runtime.spec import Spec

NS = "{http://www.w3.org/2000/svg}"
PROP = "insert-only-when-truly-aligned"


def groups(svg: str) -> dict[str, ET.Element]:
    root = ET.fromstring(svg)
    return {g.get("id", ""): g for g in root.iter(f"{NS}g")}


def test_shapes_and_colours(spec: Spec, evidence: Path, tests_dir: Path) -> None:
    (evidence / "certify.json").unlink()
    case = build_case(spec, evidence, tests_dir=tests_dir)
    drawn = groups(strategy_svg(case, "S-H1"))
    assert drawn["S-H1"].find(f"{NS}polygon") is not None  # a strategy is a parallelogram
    assert drawn[f"G-{PROP}"].find(f"{NS}rect") is not None  # a goal a rectangle
    assert drawn[f"Sn-{PROP}-proof"].find(f"{NS}circle") is not None  # a solution a circle
    red, green = COLOURS["undeveloped"], COLOURS["supported"]
    missing = drawn[f"G-{PROP}-recheck"]
    assert "undeveloped" in (missing.get("class") or "")
    assert missing.find(f"{NS}rect").get("fill") == red[1]  # type: ignore[union-attr]
    assert len(missing.findall(f"{NS}polygon")) == 1  # the undeveloped diamond
    assert f"Sn-{PROP}-recheck" not in drawn  # no solution is drawn for missing evidence
    assert drawn[f"G-{PROP}-proof"].find(f"{NS}rect").get("fill") == green[1]  # type: ignore[union-attr]
    assert "unsupported" in (drawn[f"G-{PROP}"].get("class") or "")
    overview = groups(overview_svg(case))
    assert {"G-top", "C-spec", *case.by_id["G-top"].supported_by} <= set(overview)
    assert "unsupported" in (overview["G-top"].get("class") or "")


def test_every_strategy_draws_all_its_goals_and_evidence(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    case = build_case(spec, evidence, tests_dir=tests_dir)
    for sid in case.by_id[case.root].supported_by:
        drawn = groups(strategy_svg(case, sid))
        for g in case.children(sid):
            assert g.id in drawn
            for e in case.children(g.id):
                assert e.id in drawn
                assert "supported" in (drawn[e.id].get("class") or "").split()
    svg = overview_svg(case)
    assert not re.search(r'class="[^"]*undeveloped', svg)
    uri = data_uri(svg)
    assert base64.b64decode(uri.split(",", 1)[1]).decode() == svg


def test_every_edge_from_a_strategy_starts_at_the_strategy(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    case = build_case(spec, evidence, tests_dir=tests_dir)
    for sid in ("S-H4", "S-spec", "S-operation"):
        root = ET.fromstring(strategy_svg(case, sid))
        starts = {line.get("x1") for line in root.iter(f"{NS}line") if line.get("y1") == "60.0"}
        assert len(starts) == 1, (sid, starts)  # one point: the strategy's bottom centre
    (evidence / "mutation.json").unlink()
    case = build_case(spec, evidence, tests_dir=tests_dir)
    drawn = groups(strategy_svg(case, "S-spec"))
    assert "mutation.json" in "".join(drawn["G-strength"].itertext())  # why, in its box
