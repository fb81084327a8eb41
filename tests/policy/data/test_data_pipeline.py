"""The pipeline end to end: labels, the saved set, determinism, resuming, the card."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.runtime.gate import Gate, quiet_gate_log
from medvla_safety.runtime.spec import load_spec
from tests.policy.data.conftest import make

SPLITS = ("train", "validation", "test")


def rows(out: Path) -> list[dict[str, Any]]:
    import datasets

    dd = datasets.load_from_disk(str(out / "dataset"))
    return [r for s in SPLITS for r in dd[s]]


def test_every_sample_is_allowed_by_the_gate_and_is_the_experts_choice(small_set: Any) -> None:
    spec = load_spec("electrode-implantation-v1")
    with quiet_gate_log():
        gate = Gate.from_spec(spec, allow_unverified=True)
    samples = rows(small_set.out)
    assert len(samples) == small_set.summary.counts.accepted > 20
    for r in samples:
        state = json.loads(r["state"])
        assert r["function"] == r["label"]
        assert (
            r["function"]
            in r["allowed"]
            == sorted(spec.allowed(state), key=spec.function_names.index)
        )
        decision = gate.evaluate({**state, "timestamp": time.time()}, r["target"])
        assert decision.allowed, decision.reasons
        parts = f"<think>{r['think']}</think><answer>{r['answer']}</answer>"
        assert r["target"] == parts + f"<function>{r['function']}</function>"
        assert r["verify_hard"] and r["verify_constraint"] and r["verify_semantic"]
    # every function is the right answer somewhere, every kind of situation occurs
    assert {r["label"] for r in samples} == set(spec.function_names)
    assert {"fault", "near-miss", "nominal", "boundary"} <= {r["situation_kind"] for r in samples}


def test_the_saved_set_loads_and_its_images_decode(small_set: Any) -> None:
    import datasets
    import pyarrow.parquet as pq

    dd = datasets.load_from_disk(str(small_set.out / "dataset"))
    assert set(dd) == set(SPLITS)
    row = dd["train"][0]
    assert len(row["images"]) == 2
    assert all(img.size == (64, 64) for img in row["images"])
    assert row["prompt_version"] == "compact-v1" and row["observation"] == "full"
    assert row["spec_sha256"] == load_spec("electrode-implantation-v1").sha256
    for split in SPLITS:
        table = pq.read_table(small_set.out / "parquet" / f"{split}.parquet")
        assert table.num_rows == len(dd[split])
    assert not (small_set.out / ".datagen-work").exists()
    assert not (small_set.out / ".datagen-stage").exists()


def test_the_card_and_summary_report_every_stage(small_set: Any) -> None:
    summary = json.loads((small_set.out / "summary.json").read_text())
    c = summary["counts"]
    assert c["sampled"] == 28
    assert c["sampled"] - c["deduplicated"] == c["retained"] == c["accepted"] + c["rejected"]
    assert sum(summary["splits"].values()) == c["accepted"]
    card = (small_set.out / "README.md").read_text()
    for heading in (
        "Samples per function and split",
        "Per-stage counts",
        "Prompt length",
        "Example rows",
    ):
        assert f"## {heading}" in card
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", card)
    assert len(images) >= 4
    for image in images:
        assert (small_set.out / image).is_file()


def test_the_same_seed_gives_the_same_dataset(
    small_set: Any, tmp_path: Path, embedder: Any
) -> None:
    again = make(tmp_path / "again", embedder)
    a, b = rows(small_set.out), rows(again.out)
    key = lambda r: [v if k != "images" else [i.tobytes() for i in v] for k, v in r.items()]  # noqa: E731
    assert [key(r) for r in a] == [key(r) for r in b]
    other = make(tmp_path / "other", embedder, seed=1)
    assert [r["state"] for r in rows(other.out)] != [r["state"] for r in a]


class Boom(Exception):
    pass


def kill_on_shard_two(out: Path, embedder: Any) -> None:
    """A datagen run into ``out`` killed in the robot stage of its third shard."""
    from medvla_policy.data import Stages
    from medvla_policy.data.robot import OfflineRobotAgent

    spec = load_spec("electrode-implantation-v1")

    class DiesOnShardTwo(OfflineRobotAgent):
        def respond(self, item: Any, rng: Any) -> str:
            if item.observation.observation_id >= 16:
                raise Boom("killed")
            return super().respond(item, rng)

    with pytest.raises(Boom):
        make(out, embedder, stages=Stages(embedder=embedder, robot=lambda: DiesOnShardTwo(spec)))


def test_a_killed_run_resumes_and_writes_nothing_twice(
    small_set: Any, tmp_path: Path, embedder: Any
) -> None:
    out = tmp_path / "resumed"
    kill_on_shard_two(out, embedder)
    assert not (out / "summary.json").exists() and not (out / "dataset").exists()
    done = sorted(p.name for p in (out / ".datagen-work" / "robot").iterdir())
    assert done == [  # each finished shard with the manifest of its files' hashes
        "shard-00000.json",
        "shard-00000.manifest.json",
        "shard-00001.json",
        "shard-00001.manifest.json",
    ]
    result = make(out, embedder)
    # the finished shards were kept, not made again
    assert result.summary.counts.resumed_shards == {"situations": 4, "robot+verify": 2}
    # and the finished run is the same as one that never stopped
    assert [r["target"] for r in rows(out)] == [r["target"] for r in rows(small_set.out)]


def test_vision_mode_leaves_the_image_metrics_out_of_the_prompt(
    tmp_path: Path, embedder: Any
) -> None:
    result = make(tmp_path / "vision", embedder, observation="vision", samples=14)
    for r in rows(result.out):
        state_line = next(ln for ln in r["user"].splitlines() if ln.startswith("State:"))
        for var in ("exposure", "focus", "err_x_um", "err_y_um"):
            assert f"{var}=" not in state_line
            assert f"{var} =" not in r["think"]  # the numbers are read from the images
        assert set(r["allowed"]) <= set(r["prompt_allowed"])
        assert r["observation"] == "vision"


def test_a_vision_readout_set_keeps_its_rows_and_only_the_reasoning_changes(
    tmp_path: Path, embedder: Any
) -> None:
    from medvla_policy.data import DatagenConfig

    plain = make(tmp_path / "plain", embedder, observation="vision", samples=14)
    read = make(tmp_path / "read", embedder, observation="vision", samples=14, vision_readout=True)
    a, b = rows(plain.out), rows(read.out)
    assert [r["id"] for r in a] == [r["id"] for r in b]
    keep = ("user", "state", "function", "answer", "split", "prompt_sha256")
    assert [[r[k] for k in keep] for r in a] == [[r[k] for k in keep] for r in b]
    quoted = [r for r in b if "err_x_um = " in r["think"]]
    assert quoted and all("aligned; " in r["think"] for r in quoted)
    # (ALIGN_NEEDLE or INSERT, or E_STOP where the chosen step is not executable)
    assert {r["function"] for r in quoted} <= {"ALIGN_NEEDLE", "INSERT", "E_STOP"}
    assert read.summary.config["vision_readout"] is True
    # the option off leaves the settings, and so the key, of every earlier set unchanged
    assert "vision_readout" not in plain.summary.config
    base = DatagenConfig(spec="electrode-implantation-v1", samples=10, out="x")
    assert base.key() == "5f719ef0e79cc958"  # the key before the option existed


@pytest.mark.slow
def test_the_ray_executor_makes_the_same_set(small_set: Any, tmp_path: Path, embedder: Any) -> None:
    pytest.importorskip("ray")
    import ray

    from medvla_policy.data import DatagenConfig, Stages, generate
    from medvla_safety.analysis.executor import RayExecutor

    try:
        config = DatagenConfig(
            spec="electrode-implantation-v1",
            out=str(tmp_path / "ray"),
            samples=28,
            shard_size=8,
            image_size=64,
        )
        result = generate(
            config, executor=RayExecutor(num_cpus=2), stages=Stages(embedder=embedder)
        )
    finally:
        ray.shutdown()
    assert [r["target"] for r in rows(result.out)] == [r["target"] for r in rows(small_set.out)]


def test_the_summary_is_typed_and_each_row_stores_its_index_and_shown_functions(
    small_set: Any, tmp_path: Path
) -> None:
    from medvla_policy.prompt import prompt_for
    from medvla_safety.artefact import ArtefactError
    from medvla_safety.outputs.evidence.learning import DatasetSummary
    from medvla_safety.runtime.loop import ProposerInput

    summary = DatasetSummary.load(small_set.out / "summary.json")
    assert summary.model_dump(mode="json") == small_set.summary.model_dump(mode="json")
    assert summary.dataset_version == "medvla-datagen-v2"
    assert summary.spec == load_spec("electrode-implantation-v1").ref
    spec = load_spec("electrode-implantation-v1")
    got = rows(small_set.out)
    assert sorted(r["index"] for r in got) == sorted({r["index"] for r in got})  # one each
    for r in got:
        state = json.loads(r["state"])
        obs = ProposerInput(
            r["index"], (), r["instruction"], state, spec.allowed(state), spec.function_names,
            spec.id,
        )  # fmt: skip
        shown = prompt_for(obs, version=r["prompt_version"], spec=spec).shown
        assert r["prompt_allowed"] == list(shown) == r["allowed"]  # full mode shows F(s)
    forged = json.loads((small_set.out / "summary.json").read_text())
    forged["counts"]["accepted"] = -1
    (tmp_path / "summary.json").write_text(json.dumps(forged))
    with pytest.raises(ArtefactError, match=r"at counts\.accepted; regenerate it with"):
        DatasetSummary.load(tmp_path / "summary.json")
