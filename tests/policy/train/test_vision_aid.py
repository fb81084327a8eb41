"""The vision aids: the convolutional stem, 8 px patches and the auxiliary regression loss."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from medvla_policy.train.errors import TrainError
from medvla_policy.train.run import TrainConfig, read_manifest, train


def _config(data: Path, out: Path, **kw: Any) -> TrainConfig:
    base: dict[str, Any] = {
        "data": str(data),
        "out": str(out),
        "size": "1m",
        "cot": False,
        "max_steps": 12,
        "batch_size": 4,
        "lr": 3e-3,
        "save_steps": 50,
        "image_px": 64,
    }
    return TrainConfig(**{**base, **kw})


def test_targets_are_standardised_mapped_and_masked_where_the_camera_is_down() -> None:
    from medvla_policy.model.vision_aid import UM_SCALE, aux_targets

    rows: list[dict[str, Any]] = [
        {"state": json.dumps({"camera_ok": True, "exposure": 0.2, "err_x_um": UM_SCALE})},
        {"state": json.dumps({"camera_ok": True, "exposure": 0.6, "err_x_um": -UM_SCALE})},
        {"state": {"camera_ok": False, "exposure": 0.0, "err_x_um": 300.0}},
    ]
    units = {"exposure": None, "err_x_um": "um"}
    targets, masks, (mean, std) = aux_targets(rows, ["exposure", "err_x_um"], units)
    assert masks == [[1.0, 1.0], [1.0, 1.0], [0.0, 0.0]]
    # statistics from the live rows only: exposure 0.2 / 0.6, err +-log(2)
    assert mean[0] == pytest.approx(0.4) and std[0] == pytest.approx(0.2)
    assert mean[1] == pytest.approx(0.0) and std[1] == pytest.approx(0.6931, abs=1e-4)
    assert targets[0] == pytest.approx([-1.0, 1.0]) and targets[1] == pytest.approx([1.0, -1.0])
    assert targets[2] == [0.0, 0.0]
    # given statistics are used as they are
    again, _, stats = aux_targets(rows[:1], ["exposure", "err_x_um"], units, (mean, std))
    assert again == targets[:1] and stats == (mean, std)


def _aided(stem: str, aux: bool, patch: int = 14) -> Any:
    import torch

    torch.set_num_threads(1)
    from medvla_policy.model import vision_aid
    from medvla_policy.train.backbones import build_backbone

    built = build_backbone("qwen2.5-vl", "1m", ["a b"] * 4, image_px=56, patch_px=patch)
    settings = built.model.config.to_dict()
    for key in ("model_type", "architectures", "transformers_version"):
        settings.pop(key)
    extra: dict[str, Any] = {}
    if aux:
        extra = {
            "aux_names": ["a", "b"],
            "aux_mean": [0.0, 0.0],
            "aux_std": [1.0, 1.0],
            "aux_tokens": (56 // patch // 2) ** 2,
            "aux_weight": 2.0,
        }
    config = vision_aid.MedvlaQwen2_5_VLConfig(vision_stem=stem, **extra, **settings)
    return vision_aid.MedvlaQwen2_5_VLForConditionalGeneration(config), built.processor


def _batch(processor: Any, n: int = 2) -> dict[str, Any]:
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(0)
    images = [
        Image.fromarray(rng.integers(0, 255, (56, 56, 3), dtype=np.uint8)) for _ in range(2 * n)
    ]
    text = "<|vision_start|><|image_pad|><|vision_end|>" * 2 + "a b"
    out = processor(text=[text] * n, images=images, return_tensors="pt")
    out["labels"] = out["input_ids"].clone()
    return dict(out)


def test_the_conv_stem_replaces_the_patch_embedding_and_keeps_its_shape() -> None:
    from medvla_policy.model.vision_aid import ConvPatchEmbed

    model, processor = _aided("conv", aux=False)
    embed = model.model.visual.patch_embed
    assert isinstance(embed, ConvPatchEmbed)
    batch = _batch(processor)
    out = embed(batch["pixel_values"])
    assert out.shape == (batch["pixel_values"].shape[0], model.config.vision_config.hidden_size)
    loss = model(**batch).loss
    loss.backward()
    first: Any = embed.stem[0]
    grad = first.weight.grad
    assert grad is not None and grad.abs().sum().item() > 0


def test_the_aux_loss_is_added_and_reaches_the_vision_tower() -> None:
    import torch

    model, processor = _aided("patch", aux=True)
    batch = _batch(processor)
    plain = model(**batch).loss
    targets = torch.tensor([[3.0, -3.0], [3.0, 0.0]])
    mask = torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    out = model(**batch, aux_targets=targets, aux_mask=mask)
    assert out["aux_loss"] > 0
    assert out.loss.item() == pytest.approx(plain.item() + 2.0 * out["aux_loss"].item(), rel=1e-5)
    model.zero_grad()
    model(**batch, aux_targets=targets, aux_mask=mask).loss.backward()
    with_aux = model.model.visual.patch_embed.proj.weight.grad.clone()
    model.zero_grad()
    model(**batch).loss.backward()
    assert not torch.allclose(with_aux, model.model.visual.patch_embed.proj.weight.grad)
    # a batch whose views do not match the head's token count is a clear error
    with pytest.raises(ValueError, match="auxiliary head reads"):
        model(**batch, aux_targets=targets[:1], aux_mask=mask[:1])


def test_eight_pixel_patches_give_four_times_the_tokens() -> None:
    from medvla_policy.train.backbones import build_backbone

    built = build_backbone("qwen2.5-vl", "1m", ["a b"] * 4, image_px=64, patch_px=8)
    assert built.model.config.vision_config.patch_size == 8
    assert built.processor.image_processor.patch_size == 8
    with pytest.raises(ValueError, match=r"qwen2\.5-vl only"):
        build_backbone("qwen3-vl", "1m", ["a b"] * 4, patch_px=8)
    with pytest.raises(ValueError, match="even number"):
        build_backbone("qwen2.5-vl", "1m", ["a b"] * 4, patch_px=7)


def test_defaults_leave_the_model_and_the_resume_key_unchanged() -> None:
    key = TrainConfig(data="d", out="o").run_key()
    assert not {"vision_stem", "patch_px", "aux_loss", "trainer"} & set(key)
    assert not TrainConfig(data="d", out="o").vision_aids()
    assert "aux_loss" in TrainConfig(data="d", out="o", aux_loss=0.5).run_key()


def test_bad_aid_options_are_clear_errors(train_set: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="unknown --vision-stem"):
        train(_config(train_set, tmp_path / "a", vision_stem="resnet"), progress=False)
    with pytest.raises(TrainError, match="non-negative"):
        train(_config(train_set, tmp_path / "b", aux_loss=-1.0), progress=False)
    with pytest.raises(TrainError, match="from scratch"):
        train(_config(train_set, tmp_path / "c", backbone="qwen3-vl", aux_loss=1.0), progress=False)
    with pytest.raises(TrainError, match="--trainer hf"):
        train(_config(train_set, tmp_path / "d", aux_loss=1.0, trainer="trl"), progress=False)
    assert not any((tmp_path / p).exists() for p in "abcd")


@pytest.fixture(scope="module")
def aided(train_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("aided") / "m"
    cfg = _config(train_set, out, vision_stem="conv", patch_px=8, aux_loss=1.0)
    return train(cfg, progress=False)


@pytest.mark.slow
def test_training_with_the_stem_and_the_aux_loss_lowers_the_loss(aided: Any) -> None:
    losses = [loss for _, loss in aided.losses]
    assert len(losses) >= 3 and losses[-1] < 0.7 * losses[0]
    m = read_manifest(aided.path)
    assert m is not None and m.model_type == "medvla_qwen2_5_vl"
    assert m.train.vision_stem == "conv" and m.train.aux_loss == 1.0
    config = json.loads((aided.path / "config.json").read_text())
    assert config["vision_stem"] == "conv" and config["vision_config"]["patch_size"] == 8
    assert config["aux_names"] == ["exposure", "focus", "err_x_um", "err_y_um"]
    assert config["aux_tokens"] == 16  # 64 px views, 8 px patches, 2 x 2 merge
    assert "auto_map" not in config  # no remote code


_LOAD = """
import sys, json, datasets, torch
torch.set_num_threads(1)
from medvla_safety.runtime.spec import load_spec
from medvla_policy.evaluate import observation_for
from medvla_policy.model.hf import HFVisionLanguageProposer
row = datasets.load_from_disk(sys.argv[2] + "/dataset")["test"][0]
p = HFVisionLanguageProposer(model_path=sys.argv[1], constraint="off", device="cpu",
                             max_new_tokens=24)
reply = p.propose(observation_for(row, load_spec(row["spec_id"])))
stem = type(p.model.model.visual.patch_embed).__name__
print(json.dumps({"cls": type(p.model).__name__, "stem": stem, "error": reply.error,
                  "sha": reply.meta["prompt_sha256"] == row["prompt_sha256"],
                  "raw": isinstance(reply.raw, str)}))
"""


def _fresh(script: str, *args: Path) -> Any:
    """Run ``script`` in a fresh interpreter (nothing registered beforehand but what the
    proposer imports); its last stdout line as JSON."""
    done = subprocess.run(
        [sys.executable, "-c", script, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_saved_aided_model_loads_in_a_fresh_process_and_proposes(
    aided: Any, train_set: Path
) -> None:
    got = _fresh(_LOAD, aided.path, train_set)
    assert got == {
        "cls": "MedvlaQwen2_5_VLForConditionalGeneration",
        "stem": "ConvPatchEmbed",
        "sha": True,
        "error": None,
        "raw": True,
    }


def test_the_aux_head_reads_each_view_in_order_and_pooled() -> None:
    import torch

    from medvla_policy.model.vision_aid import AuxHead

    torch.manual_seed(0)
    head = AuxHead(width=8, tokens=4, views=2, k=3)
    feats = torch.randn(5, 8, 8)
    assert head(feats).shape == (5, 3)
    # position matters (the needle offset): swapping two tokens of a view changes the output
    swapped = feats.clone()
    swapped[:, [0, 1]] = feats[:, [1, 0]]
    assert not torch.allclose(head(feats), head(swapped))
    # the pooled part sees each view on its own: one view's maximum moves the output
    louder = feats.clone()
    louder[:, 5] += 10.0
    assert not torch.allclose(head(feats), head(louder))


def _views(blur: float) -> list[Any]:
    """Two 56 px views of dark squares on a grey field, Gaussian-blurred by ``blur`` px."""
    import numpy as np
    from PIL import Image, ImageFilter

    frame = np.full((56, 56, 3), 150, np.uint8)
    frame[10:30, 12:40] = 40
    frame[36:50, 20:30] = 60
    image = Image.fromarray(frame)
    if blur:
        image = image.filter(ImageFilter.GaussianBlur(blur))
    return [image, image]


def test_the_highpass_stem_sees_blur_through_fixed_filters() -> None:
    import torch

    from medvla_policy.model.vision_aid import HIGHPASS_FEATURES, HighpassPatchEmbed

    model, processor = _aided("highpass", aux=False)
    embed = model.model.visual.patch_embed
    assert isinstance(embed, HighpassPatchEmbed)
    # the filters are fixed buffers, not parameters, and not saved (rebuilt from code on load)
    names = {n for n, _ in embed.named_parameters()}
    assert not {"filters", "mean", "std"} & names
    assert "filters" not in embed.state_dict()
    sharp, blurred = (
        processor.image_processor(images=_views(b), return_tensors="pt")["pixel_values"]
        for b in (0.0, 1.5)
    )
    f_sharp, f_blur = embed.features(sharp), embed.features(blurred)
    assert f_sharp.shape == (sharp.shape[0], HIGHPASS_FEATURES)
    # the sharpest patch's horizontal and vertical edges drop with blur, brightness does not
    assert (f_sharp[:, :2].amax(0) > f_blur[:, :2].amax(0) + 0.5).all()
    assert f_sharp[:, 9].mean() == pytest.approx(f_blur[:, 9].mean().item(), abs=0.05)
    # black views (a camera down) stay finite
    black = processor.image_processor(
        images=[img.point(lambda _: 0) for img in _views(0.0)], return_tensors="pt"
    )["pixel_values"]
    assert torch.isfinite(embed.features(black)).all()
    # training moves the learned map, never the filters: the features stay what they were
    batch = _batch(processor)
    before = embed.features(batch["pixel_values"]).clone()
    opt = torch.optim.SGD(model.parameters(), lr=0.5)
    model(**batch).loss.backward()
    first: Any = embed.map[0]
    grad = first.weight.grad
    assert grad is not None and grad.abs().sum().item() > 0
    opt.step()
    assert torch.equal(embed.features(batch["pixel_values"]), before)
    out = embed(batch["pixel_values"])
    assert out.shape == (batch["pixel_values"].shape[0], model.config.vision_config.hidden_size)


_SERVE = """
import sys, json, hashlib, datasets, torch
torch.set_num_threads(1)
from medvla_safety.runtime.spec import load_spec
from medvla_policy.evaluate import observation_for
from medvla_policy.model.hf import HFVisionLanguageProposer
row = datasets.load_from_disk(sys.argv[2] + "/dataset")["test"][0]
p = HFVisionLanguageProposer(model_path=sys.argv[1], constraint="off", device="cpu",
                             max_new_tokens=24)
obs = observation_for(row, load_spec(row["spec_id"]))
reply = p.propose(obs)
_, inputs = p.prompt_inputs(obs)
embed = p.model.model.visual.patch_embed
pixels = inputs["pixel_values"].float().contiguous()
print(json.dumps({"stem": type(embed).__name__, "error": reply.error,
                  "pixels": hashlib.sha256(pixels.numpy().tobytes()).hexdigest(),
                  "features": embed.features(pixels).tolist()}))
"""


@pytest.mark.slow
def test_a_highpass_model_trains_saves_and_serves_the_same_transform(
    train_set: Path, tmp_path: Path
) -> None:
    import hashlib

    import datasets
    import torch

    from medvla_policy.model.vision_aid import HighpassPatchEmbed
    from medvla_policy.train.backbones import build_backbone
    from medvla_policy.train.encode import encode_row

    cfg = _config(train_set, tmp_path / "hp", vision_stem="highpass", aux_loss=1.0)
    result = train(cfg, progress=False)
    losses = [loss for _, loss in result.losses]
    assert len(losses) >= 3 and losses[-1] < losses[0]
    config = json.loads((result.path / "config.json").read_text())
    assert config["vision_stem"] == "highpass"
    served = _fresh(_SERVE, result.path, train_set)
    assert served["stem"] == "HighpassPatchEmbed" and served["error"] is None
    # what training fed the stem for this row (the processor the trainer built) is what the
    # proposer feeds it at serving time, and the fixed features are the same numbers
    row = datasets.load_from_disk(str(train_set / "dataset"))["test"][0]
    built = build_backbone("qwen2.5-vl", "1m", ["a b"] * 4, image_px=cfg.image_px)
    pixels = encode_row(built.processor, row, cot=False)["pixel_values"].float().contiguous()
    assert hashlib.sha256(pixels.numpy().tobytes()).hexdigest() == served["pixels"]
    embed = HighpassPatchEmbed(14, 2, 3, 8)
    assert torch.allclose(embed.features(pixels), torch.tensor(served["features"]), atol=1e-5)
