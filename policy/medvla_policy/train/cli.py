"""``medvla-safety train``: the command function (a ``medvla_safety.commands`` plugin).

Importing this module imports typer only; torch and transformers load when the command runs.

Exit codes: 0 done, 64 bad options or data (a folder that is not a ``datagen`` set, an unknown
backbone, size or trainer, ``--lora`` without ``--pretrained``, an output folder that is
refused).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from medvla_policy.train.run import TrainConfig

__all__ = ["register", "train_command"]


def train_command(
    data: Annotated[Path, typer.Option("--data", help="A datagen output folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The model folder to write.")],
    backbone: Annotated[
        str, typer.Option(help="qwen2.5-vl, qwen3-vl, mllama, paligemma, internvl or idefics3.")
    ] = "qwen2.5-vl",
    size: Annotated[str, typer.Option(help="1m or 5m (from scratch).")] = "1m",
    cot: Annotated[bool, typer.Option("--cot/--no-cot", help="Learn the reasoning too.")] = True,
    epochs: Annotated[float, typer.Option(help="Passes over the training split.")] = 3.0,
    seed: Annotated[int, typer.Option(help="Seed of weights and data order.")] = 0,
    batch_size: Annotated[int, typer.Option(help="Samples per step.")] = 8,
    lr: Annotated[
        float | None, typer.Option(help="Peak learning rate (default 4e-4; 2e-4 fine-tuning).")
    ] = None,
    image_px: Annotated[int, typer.Option(help="Side of each view after resizing.")] = 56,
    max_samples: Annotated[
        int | None, typer.Option(help="Use only the first N training rows.")
    ] = None,
    max_steps: Annotated[int | None, typer.Option(help="Stop after N steps.")] = None,
    save_steps: Annotated[int, typer.Option(help="Checkpoint every N steps.")] = 200,
    pretrained: Annotated[
        Path | None, typer.Option(help="A local checkpoint to fine-tune (GPU).")
    ] = None,
    lora: Annotated[bool, typer.Option(help="Train LoRA adapters (PEFT); merged on save.")] = False,
    lora_r: Annotated[int, typer.Option(help="LoRA rank.")] = 16,
    bf16: Annotated[bool, typer.Option(help="bfloat16 autocast (GPU).")] = False,
    trainer: Annotated[
        str | None,
        typer.Option(
            help="hf (transformers Trainer) or trl (TRL SFTTrainer, prompt-completion); "
            "default: trl with --lora, else hf."
        ),
    ] = None,
    vision_stem: Annotated[
        str,
        typer.Option(
            help="patch (stock), conv (a convolutional stem on each vision patch) or highpass "
            "(fixed high-pass sharpness features of each patch); qwen2.5-vl from scratch."
        ),
    ] = "patch",
    patch_px: Annotated[
        int | None,
        typer.Option(help="Vision patch side in pixels (qwen2.5-vl from scratch; default 14)."),
    ] = None,
    aux_loss: Annotated[
        float,
        typer.Option(
            help="Weight of an auxiliary loss regressing the image variables (exposure, focus, "
            "needle offset) off the vision tower; 0 = off (qwen2.5-vl from scratch, --trainer hf)."
        ),
    ] = 0.0,
    roi_reader: Annotated[
        bool,
        typer.Option(
            "--roi-reader/--no-roi-reader",
            help="Train the learned ROI reader first (a small CNN on the ROI images), then the "
            "VLM on prompts carrying its line 'roi reading: ...' (a datagen --roi set).",
        ),
    ] = False,
    roi_reader_epochs: Annotated[
        int, typer.Option(help="The ROI reader's passes over the training rows.")
    ] = 20,
    roi_reader_from: Annotated[
        Path | None,
        typer.Option(
            help="Reuse the ROI reader of a model folder trained with --roi-reader on this same "
            "training split (its sha256 checked) instead of training one."
        ),
    ] = None,
    show_allowed: Annotated[
        bool, typer.Option("--fs/--no-fs", help="Show F(s) in the prompts (--no-fs: ablated).")
    ] = True,
    threads: Annotated[
        int | None, typer.Option(help="torch CPU threads (default: torch's choice).")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace OUT or an unfinished run.")] = False,
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
) -> None:
    """Train a vision-language proposer on a datagen set; the loss on the response only.

    From scratch on the CPU (random weights, a tokenizer trained on the set) or, with
    --pretrained PATH [--lora], fine-tune a local checkpoint. Checkpoints in OUT/.train-work;
    rerunning after a kill resumes. OUT loads with --policy vlm --model OUT.
    """
    from medvla_policy.train.run import TrainConfig
    from medvla_safety.outputs.cli.app import check_format

    check_format(fmt)

    config = TrainConfig(
        data=str(data),
        out=str(out),
        backbone=backbone,
        size=size,
        cot=cot,
        epochs=epochs,
        seed=seed,
        batch_size=batch_size,
        lr=lr,
        image_px=image_px,
        max_samples=max_samples,
        max_steps=max_steps,
        save_steps=save_steps,
        pretrained=None if pretrained is None else str(pretrained),
        lora=lora,
        lora_r=lora_r,
        bf16=bf16,
        trainer=trainer,
        vision_stem=vision_stem,
        patch_px=patch_px,
        aux_loss=aux_loss,
        roi_reader=roi_reader,
        roi_reader_epochs=roi_reader_epochs,
        roi_reader_from=None if roi_reader_from is None else str(roi_reader_from),
        show_allowed=show_allowed,
    )
    _run(config, threads, overwrite, fmt)


def _run(config: TrainConfig, threads: int | None, overwrite: bool, fmt: str) -> None:
    """Train ``config`` and print what was made (exit 64 on a training error)."""
    from rich.console import Console

    from medvla_policy.train.errors import TrainError
    from medvla_policy.train.run import train

    if threads is not None:
        import torch

        torch.set_num_threads(max(1, threads))
    try:
        result = train(config, overwrite=overwrite, progress=fmt != "json")
    except (TrainError, ValueError) as exc:
        Console(stderr=True).print(f"error: {exc}", markup=False, highlight=False)
        raise typer.Exit(64) from None
    m = result.manifest
    if fmt == "json":
        typer.echo(m.model_dump_json(indent=2))
        return
    t = m.train
    resumed = f", resumed from step {t.resumed_from_step}" if t.resumed_from_step else ""
    typer.echo(
        f"trained {m.summary()}: {t.steps} steps in {t.seconds:.0f} s{resumed}, "
        f"loss {t.first_loss or 0.0:.3f} -> {t.final_loss or 0.0:.3f}"
    )
    typer.echo(f"use it with: --policy vlm --model {result.path}")


def register(app: typer.Typer) -> None:
    """Add ``train`` to the ``medvla-safety`` app (a ``medvla_safety.commands`` plugin)."""
    app.command("train")(train_command)


if (
    __name__ == "__main__"
):  # pragma: no cover - ``accelerate launch -m medvla_policy.train.cli ...``
    typer.run(train_command)
