"""Issue 25: the ROI images reach a vision-mode model at serving exactly as in training."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def _rows(data: Path) -> list[Any]:
    import datasets

    ds = datasets.load_from_disk(str(data / "dataset"))
    return [r for split in ds for r in ds[split]]


def test_rows_carry_the_roi_images_after_the_views_with_their_hash(roi_set: Path) -> None:
    import numpy as np

    from medvla_policy.roi import ROI_VERSION, RoiReader, roi_digest

    shape = RoiReader().crop_shape()
    for row in _rows(roi_set):
        arrays = [np.asarray(im.convert("RGB")) for im in row["images"]]
        assert [a.shape for a in arrays] == [(64, 64, 3), (64, 64, 3), shape, shape]
        assert row["roi_version"] == ROI_VERSION
        assert row["roi_sha256"] == roi_digest(arrays[2:])  # the PNGs hold the cut pixels
        assert "then each camera's ROI" in row["user"]


def test_a_trained_roi_model_is_shown_the_training_pixels_and_hash(
    roi_set: Path, tmp_path: Path
) -> None:
    import numpy as np

    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.model.model_folder import read_manifest
    from medvla_policy.roi import ROI_VERSION
    from medvla_policy.train.run import TrainConfig, train
    from medvla_safety.runtime.spec import load_spec

    config = TrainConfig(
        data=str(roi_set),
        out=str(tmp_path / "m"),
        size="1m",
        cot=False,
        max_steps=3,
        batch_size=4,
        lr=3e-3,
        save_steps=50,
        image_px=64,
    )
    trained = train(config, progress=False)
    manifest = read_manifest(trained.path)
    assert manifest is not None and manifest.observation == "vision"
    assert getattr(manifest.train, "roi_version", None) == ROI_VERSION
    proposer = HFVisionLanguageProposer(
        model_path=trained.path, constraint="off", device="cpu", max_new_tokens=4
    )
    assert proposer.roi
    seen: list[list[Any]] = []
    processor = proposer.processor
    real_call = type(processor).__call__

    def spy(self: Any, *args: Any, **kwargs: Any) -> Any:
        seen.append([np.asarray(im) for im in kwargs.get("images") or []])
        return real_call(self, *args, **kwargs)

    type(processor).__call__ = spy
    try:
        spec = load_spec("electrode-implantation-v1")
        rows = _rows(roi_set)[:3]
        replies = [proposer.propose(observation_for(row, spec)) for row in rows]
    finally:
        type(processor).__call__ = real_call
    for row, reply, images in zip(rows, replies, seen, strict=True):
        assert reply.error is None, reply.error
        assert reply.meta["roi_sha256"] == row["roi_sha256"]
        assert reply.meta["prompt_sha256"] == row["prompt_sha256"]
        trained_images = [np.asarray(im.convert("RGB")) for im in row["images"]]
        assert len(images) == 4
        for shown, stored in zip(images, trained_images, strict=True):
            assert np.array_equal(shown, stored)
        assert float(str(reply.meta["roi_s"])) >= 0.0
    assert json.loads(rows[0]["state"])  # the states served are the rows' own


def test_the_classical_baseline_reads_the_roi_set(roi_set: Path) -> None:
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[3]
    script = root / "benchmarks" / "vision_baseline.py"
    done = subprocess.run(
        [sys.executable, str(script), "--data", str(roi_set), "--split", "train", "--depth", "3"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(got) >= {"views", "views+roi"}
    for name in ("views", "views+roi"):
        fig = got[name]
        assert 0.0 <= fig["exact_match"] <= 1.0 and fig["rows"] > 0
        assert set(fig["per_function_accuracy"]) <= {
            "ADJUST_EXPOSURE",
            "ADJUST_FOCUS",
            "ALIGN_NEEDLE",
            "E_STOP",
            "INSERT",
            "REINITIALIZE_RANGE",
            "RESTART_CAMERA",
        }
