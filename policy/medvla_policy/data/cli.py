"""``medvla-safety datagen``: the command, a ``medvla_safety.commands`` plugin.

Importing this module imports typer only; the pipeline loads when the command runs.

Exit codes: 0 done, 1 a run that failed (an unreachable agent server, a worker error), 3 a spec
error, 64 bad options (unknown spec or mode, too few samples, missing task documents).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from medvla_safety.outputs.cli.app import ExitCode, progress_bar

__all__ = ["datagen_command", "register"]


def datagen_command(
    spec: Annotated[
        str, typer.Option("--spec", help="Spec file or id (task documents beside it).")
    ] = ("electrode-implantation-v1"),
    samples: Annotated[int, typer.Option(help="Situations to draw (before dedup).")] = 30_000,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("data"),
    seed: Annotated[int, typer.Option(help="Seed of everything random.")] = 0,
    observation: Annotated[
        str, typer.Option(help="full (every measured variable) or vision (read images).")
    ] = "full",
    prompt_version: Annotated[
        str, typer.Option(help="compact-v1 (default) or state-aware-v1 (the long prompt).")
    ] = "compact-v1",
    image_size: Annotated[int, typer.Option(help="Pixels per side of each view.")] = 128,
    dedup_threshold: Annotated[
        float, typer.Option(help="Cosine at and above which samples are near duplicates.")
    ] = 0.999,
    embedder: Annotated[str, typer.Option(help="minilm or model:PATH.")] = "minilm",
    executor: Annotated[str, typer.Option(help="serial, local (processes) or ray.")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
    jobs: Annotated[int | None, typer.Option(help="Parallel workers (default: all cores).")] = None,
    agent_server: Annotated[
        str | None, typer.Option(help="OpenAI-compatible /v1 URL for LLM agents.")
    ] = None,
    agent_model: Annotated[str | None, typer.Option(help="The served model's name.")] = None,
    vision_readout: Annotated[
        bool,
        typer.Option(
            help="With --observation vision: the reasoning first reads the views out "
            "(brightness, sharpness, the needle offsets in whole um), then decides."
        ),
    ] = False,
    roi: Annotated[
        bool,
        typer.Option(
            help="With --observation vision: each row also carries both cameras' region of "
            "interest (tip and hole at 1.95 um/px, from a second magnification) after the views."
        ),
    ] = False,
    camera_faults: Annotated[
        bool,
        typer.Option(
            help="Camera-down rows fail black, frozen or noisy (by the situation), not only black."
        ),
    ] = False,
    overwrite: Annotated[
        bool, typer.Option(help="Replace a dataset or another run in OUT.")
    ] = False,
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
) -> None:
    """Generate a verified, deduplicated training set from the spec and the simulator.

    The paper's multi-agent pipeline: situations (incl. Z3 boundary states and near-misses)
    rendered in the MuJoCo plant, Human Agent instructions, dedup (embeddings + FAISS), Robot
    Agent triplets, three-level verification. Writes OUT/dataset (save_to_disk), OUT/parquet,
    OUT/README.md (dataset card), OUT/summary.json. A rerun continues a killed run.
    """
    from rich.console import Console

    from medvla_safety.errors import MedVLAError, SpecError

    err = Console(stderr=True)
    if fmt not in ("table", "json"):
        err.print(f"[red]--format must be 'table' or 'json', not {fmt!r}[/]")
        raise typer.Exit(ExitCode.USAGE)
    from medvla_policy.data.errors import DatagenError
    from medvla_policy.data.pipeline import DatagenConfig, generate
    from medvla_safety.analysis.executor import make_executor

    config = DatagenConfig(
        spec=spec,
        samples=samples,
        out=str(out),
        seed=seed,
        observation=observation,
        prompt_version=prompt_version,
        image_size=image_size,
        dedup_threshold=dedup_threshold,
        embedder=embedder,
        agent_server=agent_server,
        agent_model=agent_model,
        vision_readout=vision_readout,
        roi=roi,
        camera_faults=camera_faults,
    )
    try:
        ex = make_executor(executor, jobs=jobs, address=address)
    except (ValueError, MedVLAError) as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(ExitCode.USAGE) from None
    bars: dict[str, Any] = {}
    try:
        with progress_bar(disable=fmt == "json", transient=False) as bar:

            def progress(stage: str, done: int, total: int) -> None:
                if stage not in bars:
                    bars[stage] = bar.add_task(stage, total=total)
                bar.update(bars[stage], completed=done, total=total)

            result = generate(config, executor=ex, progress=progress, overwrite=overwrite)
    except SpecError as exc:
        for issue in exc.issues:
            err.print(str(issue), markup=False, highlight=False)
        raise typer.Exit(ExitCode.SPEC_ERROR) from None
    except DatagenError as exc:
        err.print(f"error: {exc}", markup=False, highlight=False)
        raise typer.Exit(
            ExitCode.FAILED if "agent server" in str(exc) else ExitCode.USAGE
        ) from None
    _print_summary(result.summary, out, fmt)


def _print_summary(summary: Any, out: Path, fmt: str) -> None:
    """What ``datagen`` made, as JSON or a line of counts and where it wrote them."""
    if fmt == "json":
        typer.echo(summary.model_dump_json(indent=2))
        return
    c, splits = summary.counts, summary.splits
    typer.echo(
        f"{summary.spec.id}: {c.sampled} situations, {c.deduplicated} near "
        f"duplicates dropped, {c.rejected} rejected by verification, {c.accepted} samples "
        f"(train {splits['train']}, validation {splits['validation']}, "
        f"test {splits['test']}) in {summary.seconds['total']:.1f} s"
    )
    typer.echo(f"wrote {out}/dataset, {out}/parquet, {out}/README.md, {out}/summary.json")


def register(app: typer.Typer) -> None:
    """Add ``datagen`` to the ``medvla-safety`` app (a ``medvla_safety.commands`` plugin)."""
    app.command("datagen")(datagen_command)
