"""A demos folder's card is typed: it reads back as written, and a forged one is refused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.artefact import ArtefactError
from medvla_safety.outputs.evidence.learning import DemosCard
from medvla_safety.runtime.spec import load_spec

pytest.importorskip("datasets")


def card() -> dict[str, Any]:
    return DemosCard.model_validate(
        {
            "spec": load_spec("electrode-implantation-v1").ref,
            "expert": "scripted-expert-v1",
            "episodes": 2,
            "steps": 40,
            "seed": 1000,
            "seeds": [1000, 1001],
            "image_size": 56,
            "max_rounds": 6,
            "control": {"steps_per_round": 20},
            "action_names": ["dx"],
            "state_names": ["x"],
            "outcomes": {"success": 2},
            "seconds": 1.5,
        }
    ).model_dump(mode="json")


def test_a_card_reads_back_as_written(tmp_path: Path) -> None:
    (tmp_path / "medvla_e2e.json").write_text(json.dumps(card()))
    read = DemosCard.load(tmp_path / "medvla_e2e.json")
    assert read.model_dump(mode="json") == card()
    assert read.kind == "medvla-e2e-demos" and read.seeds == (1000, 1001)


@pytest.mark.parametrize(
    ("change", "where"),
    [
        ({"kind": "medvla-e2e-pi0"}, "kind"),  # a checkpoint's card is no demos card
        ({"episodes": 0}, "episodes"),
        ({"seeds": [1000]}, "seeds"),
        ({"spec": {"id": "x"}}, "spec"),
    ],
)
def test_load_demos_refuses_a_forged_card_before_reading_the_data(
    tmp_path: Path, change: dict[str, Any], where: str
) -> None:
    from medvla_policy.e2e.demos import load_demos

    (tmp_path / "medvla_e2e.json").write_text(json.dumps({**card(), **change}))
    with pytest.raises(ArtefactError) as caught:
        load_demos(tmp_path)
    message = str(caught.value)
    assert "is not a demos card (medvla-e2e-demos)" in message and f" at {where}" in message
    assert "regenerate it with 'medvla-safety demos" in message
