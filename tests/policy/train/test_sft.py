"""TRL's SFTTrainer path: prompt–completion format, the loss on exactly the response tokens."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from medvla_policy.train.backbones import BACKBONES
from medvla_policy.train.errors import TrainError
from medvla_policy.train.run import TRL_UNSUPPORTED, TrainConfig, train

pytest.importorskip("trl")


def _rows(train_set: Path, n: int) -> Any:
    import datasets

    return datasets.load_from_disk(str(train_set / "dataset"))["train"].select(range(n))


def _sft_trainer(backbone: str, rows: Any, tmp_path: Path, cot: bool = True) -> tuple[Any, Any]:
    """An SFTTrainer as train() builds it, over ``rows`` (constructed, not run)."""
    import trl

    from medvla_policy.train.backbones import build_backbone
    from medvla_policy.train.encode import PAD_MULTIPLE, completion, sft_dataset

    built = build_backbone(
        backbone, "1m", [r["system"] + r["user"] + completion(r, cot=cot) for r in rows]
    )
    args = trl.SFTConfig(
        output_dir=str(tmp_path / "work"), completion_only_loss=True, max_length=None,
        pad_to_multiple_of=PAD_MULTIPLE, activation_checkpointing=False, bf16=False,
        use_cpu=True, report_to=[], remove_unused_columns=False, per_device_train_batch_size=2,
    )  # fmt: skip
    trainer = trl.SFTTrainer(
        model=built.model,
        args=args,
        train_dataset=sft_dataset(built.processor, rows, cot=cot),
        processing_class=built.processor,
    )
    return trainer, built.processor


@pytest.mark.parametrize("backbone", sorted(BACKBONES.keys() - {"mllama", "paligemma"}))
@pytest.mark.parametrize("cot", [True, False])
def test_the_loss_mask_covers_exactly_the_response(
    backbone: str, cot: bool, train_set: Path, tmp_path: Path
) -> None:
    import torch

    from medvla_policy.train.encode import END_OF_TURN, completion, encode_row

    rows = _rows(train_set, 3)
    trainer, processor = _sft_trainer(backbone, rows, tmp_path, cot=cot)
    batch = trainer.data_collator(list(trainer.train_dataset))
    assert batch["input_ids"].shape[1] % 64 == 0
    tok = processor.tokenizer
    for i, row in enumerate(rows):
        labels, ids = batch["labels"][i], batch["input_ids"][i]
        kept = labels != -100
        response = tok(completion(row, cot=cot) + END_OF_TURN, add_special_tokens=False)
        # the supervised tokens are exactly the response, and contiguous right after the prompt
        assert labels[kept].tolist() == response["input_ids"]
        where = kept.nonzero().flatten()
        assert where.tolist() == list(range(int(where[0]), int(where[0]) + len(where)))
        # and the same sequence and mask this project's own encoder trains on
        own = encode_row(processor, row, cot=cot)
        n = int(own["input_ids"].shape[1])
        assert torch.equal(ids[:n], own["input_ids"][0])
        assert torch.equal(labels[:n], own["labels"][0])
        assert not batch["attention_mask"][i, n:].any()  # the rest is padding
    if backbone == "qwen2.5-vl":
        own_pixels = [encode_row(processor, r)["pixel_values"] for r in rows]
        assert torch.equal(batch["pixel_values"], torch.cat(own_pixels))


@pytest.mark.slow
def test_train_through_trl_lowers_the_loss_and_loads(train_set: Path, tmp_path: Path) -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer

    cfg = TrainConfig(
        data=str(train_set), out=str(tmp_path / "m"), size="1m", max_steps=12, batch_size=4,
        lr=3e-3, trainer="trl",
    )  # fmt: skip
    result = train(cfg, progress=False)
    losses = [loss for _, loss in result.losses]
    assert result.manifest.train.trainer == "trl"
    assert len(losses) >= 3 and losses[-1] < 0.7 * losses[0]
    HFVisionLanguageProposer(model_path=result.path, constraint="off", device="cpu")


def test_trl_refuses_what_its_collator_cannot_serve(train_set: Path, tmp_path: Path) -> None:
    assert {BACKBONES[b].model_type for b in ("mllama", "paligemma")} == TRL_UNSUPPORTED
    cfg = TrainConfig(
        data=str(train_set), out=str(tmp_path / "m"), backbone="paligemma", max_steps=1,
        max_samples=2, trainer="trl",
    )  # fmt: skip
    with pytest.raises(TrainError, match="--trainer hf"):
        train(cfg, progress=False)
    assert not (tmp_path / "m").exists()  # refused before anything is written
    with pytest.raises(TrainError, match="unknown --trainer"):
        bad = TrainConfig(data=str(train_set), out=str(tmp_path / "n"), trainer="x")
        train(bad, progress=False)


@pytest.mark.slow
def test_the_cli_trains_internvl_through_trl(train_set: Path, tmp_path: Path) -> None:
    import json

    from typer.testing import CliRunner

    from medvla_safety.outputs.cli import app

    out = tmp_path / "ivl"
    res = CliRunner().invoke(
        app,
        ["train", "--data", str(train_set), "--out", str(out), "--backbone", "internvl",
         "--size", "1m", "--trainer", "trl", "--max-steps", "2", "--max-samples", "4",
         "--batch-size", "2", "--format", "json"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    m = json.loads(res.stdout)
    assert m["model_type"] == "internvl" and m["train"]["trainer"] == "trl"
    assert (out / "model.safetensors").is_file()
    bad = CliRunner().invoke(
        app, ["train", "--data", str(train_set), "--out", str(tmp_path / "x"), "--trainer", "z"]
    )
    assert bad.exit_code == 64 and "unknown --trainer" in bad.output
