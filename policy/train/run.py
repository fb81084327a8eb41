"""Train a vision-language proposer on a ``datagen`` set (``medvla-safety train``).

Two paths through one function, :func:`train`, on the transformers ``Trainer`` or TRL's
``SFTTrainer`` (``trainer="trl"``, the default with ``lora``: the prompt–completion format,
so its loss covers the completion only); both run on ``accelerate``, so ``accelerate launch``
spreads them over several GPUs:

* **from scratch** (CPU): a backbone from :mod:`policy.train.backbones` with random weights
  and a tokenizer trained on the set's own prompts and completions;
* **fine-tune** (GPU): ``pretrained=PATH`` loads a local checkpoint and its processor;
  ``lora=True`` trains PEFT LoRA adapters and merges them into the saved model.

The loss covers the response only (:mod:`policy.train.encode`). Checkpoints go to
``OUT/.train-work/``; rerunning the same command after a kill resumes from the last one (a
different configuration over an unfinished run is refused unless ``overwrite``). Seeded and
deterministic on the CPU: the same settings give the same weights, resumed or not.

The saved folder holds the model, the processor and :data:`MANIFEST` (written last): the
prompt version and observation mode the model was trained with, which the Hugging Face
proposer reads, so ``--policy vlm --model OUT`` asks exactly as in training.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

from medvla_safety.canonical import stable_settings
from policy.train.errors import TrainError

__all__ = [
    "MANIFEST",
    "MANIFEST_KIND",
    "TRAINERS",
    "TrainConfig",
    "TrainResult",
    "read_manifest",
    "train",
]

#: The file a trained model folder carries beside its weights.
MANIFEST: Final = "medvla_model.json"
#: Its ``kind`` field.
MANIFEST_KIND: Final = "medvla-trained-vlm-v1"
_WORK: Final = ".train-work"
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
        backbone: A name in :data:`policy.train.backbones.BACKBONES` (from scratch), or the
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
            :mod:`policy.vision_aid`; Qwen2.5-VL from scratch).
        patch_px: Vision patch side in pixels (Qwen2.5-VL from scratch; None: 14).
        aux_loss: Weight of the auxiliary regression loss on the image variables (exposure,
            focus, needle offset) read off the vision tower (0: off; Qwen2.5-VL from scratch).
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
}


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did: the folder, the manifest and the loss curve."""

    path: Path
    manifest: dict[str, Any]
    losses: list[tuple[int, float]]
    resumed_from: int | None


def read_manifest(model_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The training manifest of a model folder, or None when it has none (or it is unreadable).

    Example:
        >>> read_manifest("/nonexistent") is None
        True
    """
    path = Path(model_dir) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("kind") == MANIFEST_KIND else None


def _load_split(data: Path, split: str) -> Any:
    try:
        import datasets
    except ImportError as exc:  # pragma: no cover - the data extra is part of [all]
        from medvla_safety.errors import MissingDependencyError

        raise MissingDependencyError("medvla-safety train", "data", "datasets") from exc
    folder = data / "dataset"
    if not (folder / "dataset_dict.json").is_file():
        raise TrainError(f"{data} is not a datagen output folder (no {folder}/dataset_dict.json)")
    dsd = datasets.load_from_disk(str(folder))
    if split not in dsd:
        raise TrainError(f"{folder} has no {split!r} split (it has {', '.join(dsd)})")
    return dsd[split]


def _uniform(rows: Any, column: str) -> str:
    values = set(rows.unique(column))
    if len(values) != 1:
        raise TrainError(f"the set mixes {column} values {sorted(values)}; train on one")
    return str(values.pop())


def _texts(rows: Any, cot: bool) -> list[str]:
    from policy.tiny import corpus

    from .encode import completion

    out = list(corpus(n=16))
    seen: set[str] = set()
    for row in rows.select_columns(["system", "user", "target", "function", "answer"]):
        if row["system"] not in seen:
            seen.add(row["system"])
            out.append(row["system"])
        out += [row["user"], completion(row, cot=cot)]
    return out


def _build(config: TrainConfig, rows: Any) -> tuple[Any, Any]:
    """The model and processor to train (built from a config, or a local checkpoint)."""
    import torch

    if config.pretrained is not None:
        import policy.vision_aid  # noqa: F401  (registers Qwen2.5-VL with the vision aids)
        from policy.hf_processor import load_processor
        from policy.stack import import_model_stack

        _, transformers = import_model_stack("medvla-safety train --pretrained")
        path = Path(config.pretrained)
        if not path.is_dir():
            raise TrainError(f"--pretrained {path} is not a folder")
        processor = load_processor(path)  # refuses a folder that would run its own code
        model = transformers.AutoModelForImageTextToText.from_pretrained(
            str(path), local_files_only=True, dtype=torch.float32, trust_remote_code=False
        )
    else:
        from .backbones import build_backbone

        built = build_backbone(
            config.backbone,
            config.size,
            _texts(rows, config.cot),
            image_px=config.image_px,
            vocab_size=config.vocab_size,
            seed=config.seed,
            patch_px=config.patch_px,
        )
        model, processor = built.model, built.processor
        if config.vision_aids():
            model = _with_aids(config, model, processor, rows)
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


def _aux_setup(rows: Any) -> tuple[list[str], dict[str, str | None]]:
    """The image variables the auxiliary head predicts, and their units (from the spec)."""
    from medvla_safety.spec import load_spec
    from policy.vision_aid import aux_target_names

    spec_id = str(rows[0]["spec_id"])
    names = aux_target_names(spec_id)
    if not names:
        raise TrainError(f"--aux-loss: the task of {spec_id} names no image variables")
    spec = load_spec(spec_id)
    return names, {n: getattr(spec.variables.get(n), "unit", None) for n in names}


def _with_aids(config: TrainConfig, model: Any, processor: Any, rows: Any) -> Any:
    """``model`` rebuilt as Qwen2.5-VL with the vision aids ``config`` asks for."""
    import torch

    from policy import vision_aid

    aux: dict[str, Any] = {}
    if config.aux_loss > 0:
        names, units = _aux_setup(rows)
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


def _attach_aux(encoded: list[dict[str, Any]], model: Any, rows: Any) -> None:
    """Give every encoded row its auxiliary targets and mask (``1 × K`` tensors)."""
    import torch

    from policy import vision_aid

    c = model.config
    _, units = _aux_setup(rows)
    targets, masks, _ = vision_aid.aux_targets(
        [{"state": s} for s in rows["state"]], c.aux_names, units, (c.aux_mean, c.aux_std)
    )
    for enc, t, m in zip(encoded, targets, masks, strict=True):
        enc["aux_targets"] = torch.tensor([t], dtype=torch.float32)
        enc["aux_mask"] = torch.tensor([m], dtype=torch.float32)


def _rank() -> int:
    """This process's rank under ``accelerate launch`` / ``torchrun`` (0 when alone)."""
    try:
        return int(os.environ.get("RANK", "0"))
    except ValueError:
        return 0


def _model_type(config: TrainConfig) -> str:
    """``model_type`` of the model ``config`` trains ("" when it cannot be told yet)."""
    if config.pretrained is None:
        from .backbones import BACKBONES

        spec = BACKBONES.get(config.backbone)
        return spec.model_type if spec is not None else ""
    try:
        data = json.loads((Path(config.pretrained) / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return ""
    return str(data.get("model_type", "")) if isinstance(data, dict) else ""


def _import_trl() -> Any:
    try:
        import trl
    except ImportError as exc:
        from medvla_safety.errors import MissingDependencyError

        raise MissingDependencyError("--trainer trl", "train", "trl") from exc
    return trl


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.glob("*.json")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _prepare_out(config: TrainConfig, overwrite: bool) -> Path:
    out = Path(config.out)
    work = out / _WORK
    if read_manifest(out) is not None and not overwrite:
        raise TrainError(f"{out} already holds a trained model; pass --overwrite to replace it")
    run_file = work / "run.json"
    if run_file.is_file() and not overwrite:
        try:
            previous = json.loads(run_file.read_text(encoding="utf-8"))
        except ValueError:
            previous = None
        if previous != config.run_key():
            raise TrainError(
                f"{work} holds an unfinished run with other settings; rerun it as it was or "
                "pass --overwrite to start again"
            )
    elif overwrite and out.exists():
        shutil.rmtree(out)
    elif out.exists() and any(p.name != _WORK for p in out.iterdir()):
        raise TrainError(f"{out} is not empty; choose another --out or pass --overwrite")
    work.mkdir(parents=True, exist_ok=True)
    run_file.write_text(json.dumps(config.run_key(), indent=2) + "\n", encoding="utf-8")
    return work


def train(
    config: TrainConfig,
    *,
    overwrite: bool = False,
    progress: bool = True,
    callbacks: list[Any] | None = None,
    on_encoded: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train a proposer on ``config.data`` and save it to ``config.out``.

    Args:
        config: The settings.
        overwrite: Replace an existing model or an unfinished run with other settings.
        progress: Show the trainer's progress bar.
        callbacks: Extra ``transformers.TrainerCallback`` objects (tests stop a run with one).
        on_encoded: Called with the number of rows once the set is encoded.

    Returns:
        The folder, its manifest and the loss curve.

    Raises:
        TrainError: For a missing or mixed data set, a bad option or a refused output folder.
    """
    from policy.stack import import_model_stack

    torch, transformers = import_model_stack("medvla-safety train")
    from .encode import PAD_MULTIPLE, Collator, encode_row, sft_dataset

    if config.pretrained is None and config.lora:
        raise TrainError("--lora fine-tunes a checkpoint: give it with --pretrained PATH")
    if config.epochs <= 0 or config.batch_size < 1 or config.save_steps < 1:
        raise TrainError("--epochs, --batch-size and --save-steps must be positive")
    kind = config.trainer_kind()
    if kind not in TRAINERS:
        raise TrainError(f"unknown --trainer {kind!r}; use one of {', '.join(TRAINERS)}")
    model_type = _model_type(config)
    from policy.vision_aid import STEMS

    if config.vision_stem not in STEMS:
        raise TrainError(
            f"unknown --vision-stem {config.vision_stem!r}; use one of {', '.join(STEMS)}"
        )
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
    data = Path(config.data)
    rows = _load_split(data, "train")
    if config.max_samples is not None:
        rows = rows.select(range(min(config.max_samples, len(rows))))
    if len(rows) == 0:
        raise TrainError(f"{data} has no training rows")
    prompt_version = _uniform(rows, "prompt_version")
    observation = _uniform(rows, "observation")
    if _rank() == 0:
        work = _prepare_out(config, overwrite)
    else:  # another process of `accelerate launch`: rank 0 checks and prepares OUT
        work = Path(config.out) / _WORK
        work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    transformers.set_seed(config.seed)
    model, processor = _build(config, rows)
    if kind == "trl":
        encoded = sft_dataset(processor, rows, cot=config.cot)
    else:
        encoded = [encode_row(processor, row, cot=config.cot) for row in rows]
        if config.aux_loss > 0:
            _attach_aux(encoded, model, rows)
    if on_encoded is not None:
        on_encoded(len(encoded))
    tok = processor.tokenizer
    pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
    losses: list[tuple[int, float]] = []

    class _Losses(transformers.TrainerCallback):  # type: ignore[misc, name-defined]
        def on_log(self, args: Any, state: Any, control: Any, logs: Any = None, **kw: Any) -> None:
            if logs and "loss" in logs:
                losses.append((int(state.global_step), float(logs["loss"])))

    steps_per_epoch = -(-len(encoded) // config.batch_size)
    total = config.max_steps or max(1, round(config.epochs * steps_per_epoch))
    arguments: dict[str, Any] = {
        "output_dir": str(work),
        "per_device_train_batch_size": config.batch_size,
        "learning_rate": config.learning_rate(),
        "lr_scheduler_type": "cosine",
        "warmup_steps": max(0, round(config.warmup * total)),
        "max_steps": total,
        "weight_decay": 0.0,
        "logging_steps": max(1, min(25, total // 10)),
        "save_strategy": "steps",
        "save_steps": config.save_steps,
        "save_total_limit": 2,
        "seed": config.seed,
        "data_seed": config.seed,
        "dataloader_num_workers": 0,
        "remove_unused_columns": False,
        "report_to": [],
        "disable_tqdm": not progress,
        "bf16": config.bf16,
        "use_cpu": not torch.cuda.is_available(),
    }

    class _Resume:
        """Resumes through ``from_pretrained`` (the stock loader misses renamed keys).

        transformers 5 saves some VLMs (Qwen2.5-VL) under their legacy key names, which the
        stock checkpoint loader does not map back.
        """

        def _load_from_checkpoint(self, checkpoint: str, model: Any = None) -> None:
            me: Any = self
            target = model if model is not None else me.model
            if config.lora:  # adapters: the stock loader handles them
                parent: Any = super()
                parent._load_from_checkpoint(checkpoint, model)
                return
            loaded = type(target).from_pretrained(
                checkpoint, local_files_only=True, dtype=torch.float32, trust_remote_code=False
            )
            target.load_state_dict(loaded.state_dict(), strict=True)

    if kind == "trl":
        trl = _import_trl()
        args = trl.SFTConfig(
            **arguments,
            completion_only_loss=True,  # prompt–completion: the loss on the completion only
            max_length=None,  # never truncate: the image tokens sit in the prompt
            pad_to_multiple_of=PAD_MULTIPLE,
            # recompute activations only for a real checkpoint; tiny models do not need it
            activation_checkpointing=config.pretrained is not None,
        )

        class _SFT(_Resume, trl.SFTTrainer):  # type: ignore[misc, name-defined]
            pass

        trainer = _SFT(
            model=model,
            args=args,
            train_dataset=encoded,
            processing_class=processor,
            callbacks=[_Losses(), *(callbacks or [])],
        )
    else:

        class _Trainer(_Resume, transformers.Trainer):  # type: ignore[misc, name-defined]
            pass

        trainer = _Trainer(
            model=model,
            args=transformers.TrainingArguments(**arguments),
            train_dataset=encoded,
            data_collator=Collator(int(pad)),
            callbacks=[_Losses(), *(callbacks or [])],
        )
    if not progress:  # no bar, and no loss lines on stdout either (the caller reports)
        trainer.remove_callback(transformers.PrinterCallback)
    from transformers import trainer_utils

    utils: Any = trainer_utils
    last: str | None = utils.get_last_checkpoint(str(work))
    resumed = int(last.rsplit("-", 1)[1]) if last else None
    result = trainer.train(resume_from_checkpoint=last)
    seconds = time.perf_counter() - t0
    # a resumed run's state carries the log of the steps before the kill: the whole curve
    history = [
        (int(e["step"]), float(e["loss"]))
        for e in trainer.state.log_history
        if "loss" in e and "step" in e
    ]
    if history:
        losses[:] = history
    if config.lora:
        model = model.merge_and_unload()
    out = Path(config.out)
    main = bool(trainer.is_world_process_zero())  # several processes: one writes OUT
    if main:
        model.save_pretrained(out)
        processor.save_pretrained(out)
    first = rows[0]
    manifest: dict[str, Any] = {
        "kind": MANIFEST_KIND,
        "prompt_version": prompt_version,
        "observation": observation,
        "backbone": config.backbone,
        "model_type": model.config.model_type,
        "size": None if config.pretrained else config.size,
        "parameters": sum(p.numel() for p in model.parameters()),
        "cot": config.cot,
        "spec": {
            "id": first["spec_id"],
            "version": first["spec_version"],
            "sha256": first["spec_sha256"],
        },
        "dataset": {
            "path": str(data),
            "version": first["dataset_version"],
            "config_sha256": _digest(data / "dataset"),
            "train_rows": len(rows),
        },
        "train": {
            **{k: v for k, v in asdict(config).items() if k not in ("data", "out")},
            "learning_rate": config.learning_rate(),
            "trainer": kind,
            "steps": int(result.global_step),
            "samples_seen": int(result.global_step)
            * config.batch_size
            * int(trainer.args.world_size),
            "processes": int(trainer.args.world_size),
            "seconds": round(seconds, 1),
            "threads": torch.get_num_threads(),
            "resumed_from_step": resumed,
            "first_loss": losses[0][1] if losses else None,
            "final_loss": losses[-1][1] if losses else None,
        },
        "versions": {"torch": torch.__version__, "transformers": transformers.__version__},
    }
    if main:
        log = json.dumps({"losses": losses}) + "\n"
        (out / "train_log.json").write_text(log, encoding="utf-8")
        shutil.rmtree(work, ignore_errors=True)
        from policy.model_folder import weight_hashes

        manifest["weights"] = weight_hashes(out)  # loading verifies them
        (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return TrainResult(out, manifest, losses, resumed)


def manifest_summary(manifest: Mapping[str, Any]) -> str:
    """One line describing a trained model (for CLI output).

    Example:
        >>> manifest_summary({"backbone": "qwen2.5-vl", "size": "1m", "parameters": 10,
        ...                   "cot": True, "observation": "full", "prompt_version": "compact-v1"})
        'qwen2.5-vl 1m (10 parameters), CoT, observation full, prompt compact-v1'
    """
    cot = "CoT" if manifest.get("cot") else "no CoT"
    return (
        f"{manifest.get('backbone')} {manifest.get('size') or 'pretrained'} "
        f"({manifest.get('parameters'):,} parameters), {cot}, observation "
        f"{manifest.get('observation')}, prompt {manifest.get('prompt_version')}"
    )
