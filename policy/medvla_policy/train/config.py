"""What ``medvla-safety train`` takes (:class:`TrainConfig`), its checks, and what it returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from medvla_policy.train.errors import TrainError
from medvla_safety.canonical import stable_settings

if TYPE_CHECKING:
    from medvla_safety.outputs.evidence.learning import ModelManifest

__all__ = ["TRAINERS", "TRL_UNSUPPORTED", "TrainConfig", "TrainResult", "check_config"]

#: The trainers ``--trainer`` takes.
TRAINERS: Final = ("hf", "trl")
#: Model types TRL's prompt–completion collator cannot serve: Mllama's processor puts a BOS
#: before the completion and its cross-attention mask is not extended over it; PaliGemma's
#: processor wants images with every text, the completion's too.
TRL_UNSUPPORTED: Final = frozenset({"mllama", "paligemma"})


@dataclass(frozen=True)
class TrainConfig:
    """What ``medvla-safety train`` takes.

    Attributes:
        data: A ``datagen`` output folder (``DATA/dataset``).
        out: Where the trained model folder goes.
        backbone: A name in :data:`medvla_policy.train.backbones.BACKBONES` (from scratch), or the
            family of ``pretrained`` (recorded only).
        size: ``1m`` or ``5m`` (from scratch).
        cot: Learn the reasoning too (``False``: the triplet with an empty ``<think>``).
        epochs: Passes over the training split.
        seed: Seeds weights, data order and dropout.
        batch_size: Samples per step.
        lr: Peak learning rate (cosine decay after a short warm-up).
        warmup: Share of steps spent warming up.
        image_px: Side of each view after resizing (from scratch).
        vocab_size: Tokenizer vocabulary (from scratch).
        max_samples: Use only the first N training rows (tests, quick runs).
        max_steps: Stop after N optimizer steps (tests); overrides ``epochs``.
        save_steps: Checkpoint every N steps.
        pretrained: A local checkpoint folder to fine-tune instead of building one.
        lora: Train LoRA adapters (PEFT) instead of every weight.
        lora_r: LoRA rank.
        bf16: Train in bfloat16 autocast (GPU).
        trainer: ``hf`` (the transformers ``Trainer`` with this project's collator) or ``trl``
            (``trl.SFTTrainer``, prompt–completion format); None: ``trl`` with ``lora``, else
            ``hf``.
        vision_stem: ``patch`` (stock), ``conv`` (a convolutional stem on each patch) or
            ``highpass`` (fixed brightness-normalised high-pass statistics of each patch;
            :mod:`medvla_policy.model.vision_aid`; Qwen2.5-VL from scratch).
        patch_px: Vision patch side in pixels (Qwen2.5-VL from scratch; None: 14).
        aux_loss: Weight of the auxiliary regression loss on the image variables (exposure,
            focus, needle offset) read off the vision tower (0: off; Qwen2.5-VL from scratch).
        roi_reader: Train the learned ROI reader (:mod:`medvla_policy.model.roi_reader`)
            first, then the VLM on prompts that carry its line (a vision-mode ROI set).
        roi_reader_epochs: The reader's passes over the readable training rows.
        roi_reader_from: A model folder trained with ``roi_reader`` on this same training
            split whose reader is reused instead of trained again (None: train one).
        show_allowed: The prompts show F(s); False: the ablation without it (``--no-fs``,
            with ``roi_reader``; the model folder's manifest says so and the proposer asks
            the same way).
    """

    data: str
    out: str
    backbone: str = "qwen2.5-vl"
    size: str = "1m"
    cot: bool = True
    epochs: float = 3.0
    seed: int = 0
    batch_size: int = 8
    lr: float | None = None
    warmup: float = 0.03
    image_px: int = 56
    vocab_size: int = 2048
    max_samples: int | None = None
    max_steps: int | None = None
    save_steps: int = 200
    pretrained: str | None = None
    lora: bool = False
    lora_r: int = 16
    bf16: bool = False
    trainer: str | None = None
    vision_stem: str = "patch"
    patch_px: int | None = None
    aux_loss: float = 0.0
    roi_reader: bool = False
    roi_reader_epochs: int = 20
    roi_reader_from: str | None = None
    show_allowed: bool = True

    def trainer_kind(self) -> str:
        """The trainer that runs: ``trainer``, or ``trl`` with LoRA and ``hf`` otherwise."""
        if self.trainer is not None:
            return self.trainer
        return "trl" if self.lora else "hf"

    def learning_rate(self) -> float:
        """The peak rate: ``lr``, or 4e-4 from scratch and 2e-4 for a fine-tune."""
        if self.lr is not None:
            return self.lr
        return 4e-4 if self.pretrained is None else 2e-4

    def run_key(self) -> dict[str, Any]:
        """The settings a resumed run must share with the run it continues.

        Options added later (``trainer``, the vision aids) are left out while they hold their
        defaults, so runs started before they existed still resume.
        """
        return stable_settings(self, exclude=("out", "save_steps"), later=_LATER_DEFAULTS)

    def vision_aids(self) -> bool:
        """Whether the model gets a vision aid (a conv or high-pass stem, the auxiliary head)."""
        return self.vision_stem != "patch" or self.aux_loss > 0


#: Options added after the first runs, with their defaults (see :meth:`TrainConfig.run_key`).
_LATER_DEFAULTS: Final[dict[str, Any]] = {
    "trainer": None,
    "vision_stem": "patch",
    "patch_px": None,
    "aux_loss": 0.0,
    "roi_reader": False,
    "roi_reader_epochs": 20,
    "roi_reader_from": None,
    "show_allowed": True,
}


@dataclass(frozen=True)
class TrainResult:
    """What :func:`~medvla_policy.train.run.train` did: the folder, manifest and loss curve."""

    path: Path
    manifest: ModelManifest
    losses: list[tuple[int, float]]
    resumed_from: int | None


def check_config(config: TrainConfig, model_type: str) -> str:
    """Refuse inconsistent options before anything is loaded; the trainer kind that runs.

    Raises:
        TrainError: For an option that cannot work with the others.
    """
    if config.pretrained is None and config.lora:
        raise TrainError("--lora fine-tunes a checkpoint: give it with --pretrained PATH")
    if config.epochs <= 0 or config.batch_size < 1 or config.save_steps < 1:
        raise TrainError("--epochs, --batch-size and --save-steps must be positive")
    kind = config.trainer_kind()
    if kind not in TRAINERS:
        raise TrainError(f"unknown --trainer {kind!r}; use one of {', '.join(TRAINERS)}")
    from medvla_policy.model.vision_aid import STEMS

    if config.vision_stem not in STEMS:
        raise TrainError(
            f"unknown --vision-stem {config.vision_stem!r}; use one of {', '.join(STEMS)}"
        )
    if config.roi_reader_from is not None and not config.roi_reader:
        raise TrainError("--roi-reader-from reuses a reader: give it with --roi-reader")
    if not config.show_allowed and not config.roi_reader:
        raise TrainError("--no-fs is the ablation of the ROI reader's prompt: give --roi-reader")
    if config.roi_reader_epochs < 1:
        raise TrainError("--roi-reader-epochs must be at least 1")
    if not config.aux_loss >= 0:
        raise TrainError("--aux-loss must be a non-negative weight")
    if (config.vision_aids() or config.patch_px is not None) and (
        config.pretrained is not None or config.backbone != "qwen2.5-vl"
    ):
        raise TrainError(
            "--vision-stem, --patch-px and --aux-loss build a Qwen2.5-VL from scratch: use "
            "--backbone qwen2.5-vl without --pretrained"
        )
    if config.aux_loss > 0 and kind != "hf":
        raise TrainError("--aux-loss needs --trainer hf (the collator carries its targets)")
    if kind == "trl" and model_type in TRL_UNSUPPORTED:
        raise TrainError(
            f"--trainer trl cannot train {model_type}: TRL's prompt–completion collator does not "
            "handle its processor; use --trainer hf (the same loss on the response only)"
        )
    return kind
