"""Train a vision-language proposer on a ``datagen`` set (``medvla-safety train``).

Two paths through one function, :func:`train`, on the transformers ``Trainer`` or TRL's
``SFTTrainer`` (``trainer="trl"``, the default with ``lora``: the prompt–completion format,
so its loss covers the completion only); both run on ``accelerate``, so ``accelerate launch``
spreads them over several GPUs:

* **from scratch** (CPU): a backbone from :mod:`medvla_policy.train.backbones` with random weights
  and a tokenizer trained on the set's own prompts and completions;
* **fine-tune** (GPU): ``pretrained=PATH`` loads a local checkpoint and its processor;
  ``lora=True`` trains PEFT LoRA adapters and merges them into the saved model.

The loss covers the response only (:mod:`medvla_policy.train.encode`). Checkpoints go to
``OUT/.train-work/``; rerunning the same command after a kill resumes from the last one (a
different configuration over an unfinished run is refused unless ``overwrite``). Seeded and
deterministic on the CPU: the same settings give the same weights, resumed or not.

The saved folder holds the model, the processor and :data:`MANIFEST` (written last): the
prompt version and observation mode the model was trained with, which the Hugging Face
proposer reads, so ``--policy vlm --model OUT`` asks exactly as in training.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from medvla_policy.train.assemble import attach_aux, build, import_trl, model_type
from medvla_policy.train.assemble import with_aids as _with_aids
from medvla_policy.train.config import (
    TRAINERS,
    TRL_UNSUPPORTED,
    TrainConfig,
    TrainResult,
    check_config,
)
from medvla_policy.train.data import load_split as _load_split
from medvla_policy.train.data import uniform
from medvla_policy.train.errors import TrainError
from medvla_policy.train.manifest import (
    MANIFEST,
    MANIFEST_KIND,
    manifest_for,
    manifest_summary,
    read_manifest,
)

__all__ = [
    "MANIFEST",
    "MANIFEST_KIND",
    "TRAINERS",
    "TRL_UNSUPPORTED",
    "TrainConfig",
    "TrainResult",
    "manifest_summary",
    "read_manifest",
    "train",
]

# ``_load_split`` and ``_with_aids`` keep their old import path here (evaluate, benchmarks).
_ALIASES = (_load_split, _with_aids)
_WORK: Final = ".train-work"


def _rank() -> int:
    """This process's rank under ``accelerate launch`` / ``torchrun`` (0 when alone)."""
    try:
        return int(os.environ.get("RANK", "0"))
    except ValueError:
        return 0


def _prepare_out(config: TrainConfig, overwrite: bool) -> Path:
    out = Path(config.out)
    work = out / _WORK
    if (out / MANIFEST).exists() and not overwrite:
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


def _arguments(config: TrainConfig, work: Path, total: int, progress: bool) -> dict[str, Any]:
    """The ``TrainingArguments`` both trainers share."""
    import torch

    return {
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


def _make_trainer(
    config: TrainConfig,
    kind: str,
    model: Any,
    processor: Any,
    encoded: Any,
    arguments: dict[str, Any],
    callbacks: list[Any],
) -> Any:
    """The transformers ``Trainer`` or TRL ``SFTTrainer``, resuming through ``from_pretrained``."""
    import torch
    import transformers

    from medvla_policy.train.encode import PAD_MULTIPLE, Collator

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
        trl = import_trl()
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

        return _SFT(
            model=model,
            args=args,
            train_dataset=encoded,
            processing_class=processor,
            callbacks=callbacks,
        )
    tok = processor.tokenizer
    pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id

    class _Trainer(_Resume, transformers.Trainer):
        pass

    return _Trainer(
        model=model,
        args=transformers.TrainingArguments(**arguments),
        train_dataset=encoded,
        data_collator=Collator(int(pad)),
        callbacks=callbacks,
    )


def _encode(config: TrainConfig, kind: str, model: Any, processor: Any, rows: Any) -> Any:
    from medvla_policy.train.encode import encode_row, sft_dataset

    if kind == "trl":
        return sft_dataset(processor, rows, cot=config.cot)
    encoded = [encode_row(processor, row, cot=config.cot) for row in rows]
    if config.aux_loss > 0:
        attach_aux(encoded, model, rows)
    return encoded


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
    from medvla_policy.model.stack import import_model_stack

    torch, transformers = import_model_stack("medvla-safety train")
    kind = check_config(config, model_type(config))
    data = Path(config.data)
    rows = _load_split(data, "train")
    if config.max_samples is not None:
        rows = rows.select(range(min(config.max_samples, len(rows))))
    if len(rows) == 0:
        raise TrainError(f"{data} has no training rows")
    prompt_version = uniform(rows, "prompt_version")
    observation = uniform(rows, "observation")
    roi_version = uniform(rows, "roi_version") if "roi_version" in rows.column_names else ""
    _check_roi(config, roi_version, observation, prompt_version)
    if _rank() == 0:
        work = _prepare_out(config, overwrite)
    else:  # another process of `accelerate launch`: rank 0 checks and prepares OUT
        work = Path(config.out) / _WORK
        work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    reader, readings = None, dict[str, dict[str, str]]()
    if config.roi_reader:  # the reader first; the VLM learns on prompts with its line
        from medvla_policy.train.reader_rows import with_reader

        reader, rows, readings = with_reader(config, rows)
        prompt_version = uniform(rows, "prompt_version")
    transformers.set_seed(config.seed)
    model, processor = build(config, rows)
    encoded = _encode(config, kind, model, processor, rows)
    if on_encoded is not None:
        on_encoded(len(encoded))
    losses: list[tuple[int, float]] = []

    class _Losses(transformers.TrainerCallback):  # type: ignore[misc, name-defined]
        def on_log(self, args: Any, state: Any, control: Any, logs: Any = None, **kw: Any) -> None:
            if logs and "loss" in logs:
                losses.append((int(state.global_step), float(logs["loss"])))

    steps_per_epoch = -(-len(encoded) // config.batch_size)
    total = config.max_steps or max(1, round(config.epochs * steps_per_epoch))
    trainer = _make_trainer(
        config,
        kind,
        model,
        processor,
        encoded,
        _arguments(config, work, total, progress),
        [_Losses(), *(callbacks or [])],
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
    world = int(trainer.args.world_size)
    manifest = manifest_for(
        config,
        rows,
        model,
        prompt_version=prompt_version,
        observation=observation,
        run={
            "trainer": kind,
            "steps": int(result.global_step),
            "samples_seen": int(result.global_step) * config.batch_size * world,
            "processes": world,
            "seconds": round(seconds, 1),
            "threads": torch.get_num_threads(),
            "resumed_from_step": resumed,
            "first_loss": losses[0][1] if losses else None,
            "final_loss": losses[-1][1] if losses else None,
            **({"roi_version": roi_version} if roi_version else {}),
        },
        versions={"torch": torch.__version__, "transformers": transformers.__version__},
    )
    if main:
        manifest = _finish_folder(out, work, manifest, losses, reader, readings)
    return TrainResult(out, manifest, losses, resumed)


def _finish_folder(
    out: Path,
    work: Path,
    manifest: Any,
    losses: list[tuple[int, float]],
    reader: Any,
    readings: dict[str, dict[str, str]],
) -> Any:
    """Write the loss log, the reader (with its readings) and, last, the manifest."""
    from medvla_policy.model.model_folder import READER_FILE, weight_hashes
    from medvla_policy.train.reader_rows import write_readings
    from medvla_safety.outputs.evidence.learning import RoiReaderInfo

    log = json.dumps({"losses": losses}) + "\n"
    (out / "train_log.json").write_text(log, encoding="utf-8")
    shutil.rmtree(work, ignore_errors=True)
    update: dict[str, Any] = {"weights": weight_hashes(out)}  # loading checks them
    if reader is not None:
        write_readings(out, readings)
        update["roi_reader"] = RoiReaderInfo(
            file=READER_FILE,
            sha256=reader.save(out),
            version=reader.info["version"],
            figures=reader.info,
        )
    manifest = manifest.model_copy(update=update)
    (out / MANIFEST).write_text(manifest.model_dump_json(indent=2) + "\n", encoding="utf-8")
    return manifest


#: Backbones whose processors are known here to take the two views and the two ROI images.
ROI_BACKBONES = ("qwen2.5-vl",)


def _check_roi(config: TrainConfig, roi_version: str, observation: str, prompt: str) -> None:
    """Refuse a set with the ROI images (``datagen --roi``) where they cannot be read.

    And ``--roi-reader`` on a set it cannot read (no ROI, not vision, not compact).
    """
    from medvla_policy.train.reader_rows import check_reader_set

    check_reader_set(config, roi_version, observation, prompt)
    if not roi_version:
        return
    if config.backbone not in ROI_BACKBONES:
        raise TrainError(
            f"the set carries the ROI images ({roi_version}): four images per prompt, which "
            f"only {', '.join(ROI_BACKBONES)} is set up for here; use --backbone qwen2.5-vl"
        )
    if config.vision_aids():
        raise TrainError(
            "--vision-stem/--aux-loss do not yet handle the ROI images; train the ROI set "
            "without them"
        )
