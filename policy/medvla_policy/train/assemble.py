"""The model ``train`` trains: built from a backbone config or a local checkpoint, with aids.

:func:`build` returns the model and processor (LoRA adapters attached when asked); :func:`with_aids`
rebuilds a from-scratch Qwen2.5-VL with the vision aids of :mod:`medvla_policy.model.vision_aid`;
:func:`attach_aux` gives encoded rows their auxiliary targets.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from medvla_policy.train.config import TrainConfig
from medvla_policy.train.errors import TrainError

__all__ = ["attach_aux", "build", "import_trl", "model_type", "with_aids"]


def build(config: TrainConfig, rows: Any) -> tuple[Any, Any]:
    """The model and processor to train (built from a config, or a local checkpoint)."""
    import torch

    if config.pretrained is not None:
        import medvla_policy.model.vision_aid  # noqa: F401  (registers Qwen2.5-VL with the vision aids)
        from medvla_policy.model.hf_processor import load_processor
        from medvla_policy.model.stack import import_model_stack

        _, transformers = import_model_stack("medvla-safety train --pretrained")
        path = Path(config.pretrained)
        if not path.is_dir():
            raise TrainError(f"--pretrained {path} is not a folder")
        processor = load_processor(path)  # refuses a folder that would run its own code
        model = transformers.AutoModelForImageTextToText.from_pretrained(
            str(path), local_files_only=True, dtype=torch.float32, trust_remote_code=False
        )
    else:
        from medvla_policy.train.backbones import build_backbone
        from medvla_policy.train.data import texts

        built = build_backbone(
            config.backbone,
            config.size,
            texts(rows, config.cot),
            image_px=config.image_px,
            vocab_size=config.vocab_size,
            seed=config.seed,
            patch_px=config.patch_px,
        )
        model, processor = built.model, built.processor
        if config.vision_aids():
            model = with_aids(config, model, processor, rows)
    if config.lora:
        try:
            import peft
        except ImportError as exc:
            from medvla_safety.errors import MissingDependencyError

            raise MissingDependencyError("--lora", "train", "peft") from exc
        lora = peft.LoraConfig(
            r=config.lora_r,
            lora_alpha=2 * config.lora_r,
            lora_dropout=0.05,
            target_modules=["q_proj", "k_proj", "v_proj", "o_proj"],
            task_type="CAUSAL_LM",
        )
        model = peft.get_peft_model(model, lora)
    return model, processor


def aux_setup(rows: Any) -> tuple[list[str], dict[str, str | None]]:
    """The image variables the auxiliary head predicts, and their units (from the spec)."""
    from medvla_policy.model.vision_aid import aux_target_names
    from medvla_safety.runtime.spec import load_spec

    spec_id = str(rows[0]["spec_id"])
    names = aux_target_names(spec_id)
    if not names:
        raise TrainError(f"--aux-loss: the task of {spec_id} names no image variables")
    spec = load_spec(spec_id)
    return names, {n: getattr(spec.variables.get(n), "unit", None) for n in names}


def with_aids(config: TrainConfig, model: Any, processor: Any, rows: Any) -> Any:
    """``model`` rebuilt as Qwen2.5-VL with the vision aids ``config`` asks for."""
    import torch

    from medvla_policy.model import vision_aid

    aux: dict[str, Any] = {}
    if config.aux_loss > 0:
        names, units = aux_setup(rows)
        _, _, (mean, std) = vision_aid.aux_targets(
            [{"state": s} for s in rows["state"]], names, units
        )
        first = rows[0]["images"]
        grid = processor.image_processor(
            images=[im.convert("RGB") for im in first], return_tensors="pt"
        )["image_grid_thw"]
        merge = int(model.config.vision_config.spatial_merge_size)
        tokens = {int(t * h * w) // merge**2 for t, h, w in grid.tolist()}
        if len(tokens) != 1:
            raise TrainError("--aux-loss needs views of one size (the rows' views differ)")
        aux = {
            "aux_names": names,
            "aux_mean": mean,
            "aux_std": std,
            "aux_tokens": tokens.pop(),
            "aux_views": len(first),
            "aux_weight": config.aux_loss,
        }
    settings = model.config.to_dict()
    for key in ("model_type", "architectures", "transformers_version"):
        settings.pop(key, None)
    image_processor = processor.image_processor
    pixels: dict[str, Any] = {
        "pixel_mean": list(getattr(image_processor, "image_mean", None) or vision_aid.PIXEL_MEAN),
        "pixel_std": list(getattr(image_processor, "image_std", None) or vision_aid.PIXEL_STD),
    }
    aided = vision_aid.MedvlaQwen2_5_VLConfig(
        vision_stem=config.vision_stem, **pixels, **aux, **settings
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        new = vision_aid.MedvlaQwen2_5_VLForConditionalGeneration(aided)
    new.generation_config = model.generation_config
    return new


def attach_aux(encoded: list[dict[str, Any]], model: Any, rows: Any) -> None:
    """Give every encoded row its auxiliary targets and mask (``1 × K`` tensors)."""
    import torch

    from medvla_policy.model import vision_aid

    c = model.config
    _, units = aux_setup(rows)
    targets, masks, _ = vision_aid.aux_targets(
        [{"state": s} for s in rows["state"]], c.aux_names, units, (c.aux_mean, c.aux_std)
    )
    for enc, t, m in zip(encoded, targets, masks, strict=True):
        enc["aux_targets"] = torch.tensor([t], dtype=torch.float32)
        enc["aux_mask"] = torch.tensor([m], dtype=torch.float32)


def model_type(config: TrainConfig) -> str:
    """``model_type`` of the model ``config`` trains ("" when it cannot be told yet)."""
    if config.pretrained is None:
        from medvla_policy.train.backbones import BACKBONES

        spec = BACKBONES.get(config.backbone)
        return spec.model_type if spec is not None else ""
    try:
        data = json.loads((Path(config.pretrained) / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return ""
    return str(data.get("model_type", "")) if isinstance(data, dict) else ""


def import_trl() -> Any:
    """The ``trl`` module (its absence is a :class:`MissingDependencyError`)."""
    try:
        import trl
    except ImportError as exc:
        from medvla_safety.errors import MissingDependencyError

        raise MissingDependencyError("--trainer trl", "train", "trl") from exc
    return trl
