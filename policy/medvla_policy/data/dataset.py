"""Stage 6: the dataset (``datasets`` DatasetDict + Parquet), its card and its summary.

Columns are documented in docs/data.md; :data:`COLUMNS` is the list, in order.
"""

from __future__ import annotations

import json
import statistics
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from medvla_policy.data.documents import TaskDocuments
from medvla_policy.data.shards import read_views, views_path
from medvla_safety.outputs.evidence.learning import DatasetSummary
from medvla_safety.runtime.gate.proposal import Proposal, parse_proposal
from medvla_safety.runtime.spec import Spec

__all__ = ["COLUMNS", "SPLITS", "features", "write_outputs"]

SPLITS = ("train", "validation", "test")
COLUMNS = (
    "id",
    "index",
    "split",
    "dataset_version",
    "spec_id",
    "spec_version",
    "spec_sha256",
    "documents_sha256",
    "prompt_version",
    "observation",
    "situation_kind",
    "situation",
    "instruction",
    "state",
    "allowed",
    "prompt_allowed",
    "system",
    "user",
    "prompt_sha256",
    "images",
    "roi_version",
    "roi_sha256",
    "camera_fault",
    "label",
    "rule",
    "think",
    "answer",
    "function",
    "target",
    "verify_hard",
    "verify_constraint",
    "verify_semantic",
    "verify_reasons",
)


def features() -> Any:
    """The ``datasets.Features`` of every split."""
    import datasets as ds

    text = ds.Value("string")
    names = ds.List(ds.Value("string"))
    spec = {c: text for c in COLUMNS}
    spec.update(
        index=ds.Value("int64"),
        allowed=names,
        prompt_allowed=names,
        verify_reasons=names,
        images=ds.List(ds.Image()),
        verify_hard=ds.Value("bool"),
        verify_constraint=ds.Value("bool"),
        verify_semantic=ds.Value("bool"),
    )
    return ds.Features({c: spec[c] for c in COLUMNS})


def _record(
    r: Mapping[str, Any], spec: Spec, docs: TaskDocuments, cfg: Any, images: Sequence[bytes]
) -> dict[str, Any]:
    from medvla_policy.data.config import DATASET_VERSION

    parsed = parse_proposal(r["raw"], spec.function_names)
    assert isinstance(parsed, Proposal)  # only verified samples get here
    state = r["state"]
    return {
        "id": f"{cfg.seed}-{int(r['index']):06d}",
        "index": int(r["index"]),
        "split": r["split"],
        "dataset_version": DATASET_VERSION,
        "spec_id": spec.id,
        "spec_version": spec.version,
        "spec_sha256": spec.sha256,
        "documents_sha256": docs.sha256,
        "prompt_version": cfg.prompt_version,
        "observation": cfg.observation,
        "situation_kind": r["kind"],
        "situation": r["name"],
        "instruction": r["instruction"],
        "state": json.dumps(state, sort_keys=False),
        "allowed": [f for f in spec.function_names if f in spec.allowed(state)],
        "prompt_allowed": list(r["prompt_allowed"]),
        "system": r["system"],
        "user": r["user"],
        "prompt_sha256": r["prompt_sha256"],
        "images": [{"bytes": b, "path": None} for b in images],
        "roi_version": str(r.get("roi_version", "")),
        "roi_sha256": str(r.get("roi_sha256", "")),
        "camera_fault": str(r.get("camera_fault", "")),
        "label": r["label"],
        "rule": r["rule"],
        "think": parsed.think,
        "answer": parsed.answer,
        "function": parsed.function,
        "target": r["raw"],
        "verify_hard": bool(r["hard"]),
        "verify_constraint": bool(r["constraint"]),
        "verify_semantic": bool(r["semantic"]),
        "verify_reasons": list(r["reasons"]),
    }


def _generate(
    rows: list[dict[str, Any]], work: str, where: dict[int, tuple[int, int]], ctx: Any
) -> Any:
    spec, docs, cfg = ctx
    cache: dict[int, list[list[bytes]]] = {}
    for r in rows:
        k, pos = where[int(r["index"])]
        if k not in cache:
            cache.clear()
            cache[k] = read_views(views_path(Path(work), k))
        yield _record(r, spec, docs, cfg, cache[k][pos])


def _lengths(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    chars = [len(r["system"]) + len(r["user"]) for r in rows]
    words = [len((r["system"] + " " + r["user"]).split()) for r in rows]
    if not chars:
        return {}

    def stats(xs: list[int]) -> dict[str, float]:
        xs = sorted(xs)
        return {
            "min": xs[0],
            "median": statistics.median(xs),
            "p95": xs[int(0.95 * (len(xs) - 1))],
            "max": xs[-1],
            "mean": round(statistics.fmean(xs), 1),
        }

    return {"chars": stats(chars), "words": stats(words)}


def _plots(
    stage: Path,
    table: Mapping[str, Mapping[str, int]],
    rows: Sequence[Mapping[str, Any]],
    functions: Sequence[str],
) -> list[str]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    (stage / "plots").mkdir(exist_ok=True)
    made = []
    fig, ax = plt.subplots(figsize=(8, 3.5))
    bottom = [0] * len(functions)
    for split in SPLITS:
        vals = [table.get(split, {}).get(f, 0) for f in functions]
        ax.bar(functions, vals, bottom=bottom, label=split)
        bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
    ax.set_ylabel("samples")
    ax.set_title("samples per function and split")
    ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    ax.legend()
    fig.tight_layout()
    fig.savefig(stage / "plots" / "functions.png", dpi=100)
    plt.close(fig)
    made.append("plots/functions.png")
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.hist([len(r["system"]) + len(r["user"]) for r in rows], bins=30)
    ax.set_xlabel("prompt length (characters, system + user)")
    ax.set_ylabel("samples")
    fig.tight_layout()
    fig.savefig(stage / "plots" / "prompt_lengths.png", dpi=100)
    plt.close(fig)
    made.append("plots/prompt_lengths.png")
    return made


def _card(
    summary: DatasetSummary, examples: Sequence[Mapping[str, Any]], plots: Sequence[str]
) -> str:
    spec, c, cfg = summary.spec, summary.counts, summary.config
    agents = summary.agents if isinstance(summary.agents, str) else summary.agents["model"]
    threshold = cfg["dedup_threshold"]
    functions = summary.functions
    lines = [
        "---",
        "license: apache-2.0",
        "task_categories: [image-text-to-text]",
        "configs:",
        "- config_name: default",
        "  data_files:",
        *[f"  - {{split: {s}, path: parquet/{s}.parquet}}" for s in SPLITS],
        "---",
        "",
        f"# Training data for {spec.id} (MedVLA decision triplets)",
        "",
        f"Made by `medvla-safety datagen` ({summary.dataset_version}): spec `{spec.id}` "
        f"{spec.version} (sha256 `{spec.sha256[:16]}…`), task documents sha256 "
        f"`{summary.documents_sha256[:16]}…`, prompt `{cfg['prompt_version']}`, "
        f"observation `{cfg['observation']}`, seed {cfg['seed']}, "
        f"agents: {agents}, "
        f"embedder `{summary.embedder}`. Columns: docs/data.md of medvla-safety.",
        "",
        "Load it with `datasets.load_from_disk('dataset')` or from the Parquet files.",
        "",
        "## Samples per function and split",
        "",
        "| function | " + " | ".join(SPLITS) + " | all |",
        "|---|" + "---:|" * (len(SPLITS) + 1),
    ]
    table = summary.per_split
    for f in functions:
        vals = [table.get(s, {}).get(f, 0) for s in SPLITS]
        lines.append(f"| {f} | " + " | ".join(map(str, vals)) + f" | {sum(vals)} |")
    totals = [sum(table.get(s, {}).values()) for s in SPLITS]
    lines.append("| **all** | " + " | ".join(map(str, totals)) + f" | {sum(totals)} |")
    lines += [
        "",
        "## Per-stage counts",
        "",
        "| stage | samples |",
        "|---|---:|",
        f"| situations sampled | {c.sampled} |",
        *[f"| … of kind {k} | {v} |" for k, v in sorted(c.by_kind.items())],
        f"| dropped as near duplicates (threshold {threshold}) | {c.deduplicated} |",
        f"| retained for the Robot Agent | {c.retained} |",
        f"| rejected by the Verification Agent | {c.rejected} |",
        *[f"| … at level {k} | {v} |" for k, v in sorted(c.rejected_by_level.items())],
        f"| accepted | {c.accepted} |",
        "",
    ]
    if c.rejected_by_reason:
        lines += ["Rejections by reason:", ""]
        lines += [
            f"- {v} × {k}" for k, v in sorted(c.rejected_by_reason.items(), key=lambda kv: -kv[1])
        ]
        lines.append("")
    pl = summary.prompt_length
    if pl:
        lines += [
            "## Prompt length (system + user)",
            "",
            "| measure | min | median | p95 | max | mean |",
            "|---|---:|---:|---:|---:|---:|",
            *[
                f"| {k} | {v['min']} | {v['median']} | {v['p95']} | {v['max']} | {v['mean']} |"
                for k, v in pl.items()
            ],
            "",
        ]
    if plots:
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    if examples:
        lines += ["## Example rows", ""]
        for ex in examples:
            lines += [
                f"### {ex['id']} ({ex['split']}, {ex['situation_kind']}: {ex['situation']})",
                "",
                " ".join(f"![view {i + 1}]({p})" for i, p in enumerate(ex["image_paths"])),
                "",
                "```text",
                ex["user"],
                "```",
                "",
                f"Target: `{ex['target']}`",
                "",
            ]
    return "\n".join(lines)


def write_outputs(
    stage: Path,
    work: Path,
    spec: Spec,
    docs: TaskDocuments,
    cfg: Any,
    accepted: list[dict[str, Any]],
    rejected: list[dict[str, Any]],
    counts: dict[str, Any],
    where: dict[int, tuple[int, int]],
    extra: Mapping[str, Any],
) -> DatasetSummary:
    """Write the dataset, Parquet files, rejected samples, plots and card into ``stage``.

    Returns:
        The summary (the caller adds the timings and writes ``summary.json``).
    """
    import datasets as ds

    from medvla_policy.data.config import DATASET_VERSION

    feats = features()
    cache = work / "hf-cache"
    parts = {}
    ctx = (spec, docs, cfg)
    for split in SPLITS:
        rows = sorted((r for r in accepted if r["split"] == split), key=lambda r: int(r["index"]))
        if rows:
            parts[split] = ds.Dataset.from_generator(
                _generate,
                features=feats,
                cache_dir=str(cache),
                gen_kwargs={"rows": rows, "work": str(work), "where": where, "ctx": ctx},
            )
        else:
            parts[split] = ds.Dataset.from_dict({c: [] for c in feats}, features=feats)
    dd = ds.DatasetDict(parts)
    # an empty split needs one (empty) shard, or datasets cannot load it back
    empty = {s: 1 for s, d in dd.items() if len(d) == 0}
    dd.save_to_disk(str(stage / "dataset"), num_shards=empty or None)
    (stage / "parquet").mkdir()
    for split, d in dd.items():
        d.to_parquet(str(stage / "parquet" / f"{split}.parquet"))
    with (stage / "rejected.jsonl").open("w", encoding="utf-8") as f:
        for r in rejected:
            keep = {
                k: r[k]
                for k in (
                    "index",
                    "kind",
                    "name",
                    "label",
                    "instruction",
                    "state",
                    "raw",
                    "reasons",
                )
            }
            f.write(json.dumps(keep) + "\n")
    functions = list(spec.function_names)
    per_split = {
        s: {f: n for f, n in Counter(r["label"] for r in accepted if r["split"] == s).items()}
        for s in SPLITS
    }
    plots = _plots(stage, per_split, accepted, functions)
    examples: list[dict[str, Any]] = []
    (stage / "plots" / "examples").mkdir(parents=True, exist_ok=True)
    seen: set[str] = set()
    for split in SPLITS:
        d = dd[split]
        for i in range(len(d)):
            if len(examples) >= 4:
                break
            row = d[i]
            if row["label"] in seen:
                continue
            seen.add(row["label"])
            paths = []
            for j, img in enumerate(row["images"]):
                p = f"plots/examples/{row['id']}-view{j + 1}.png"
                img.save(stage / p)
                paths.append(p)
            examples.append(
                {
                    **{
                        k: row[k]
                        for k in ("id", "split", "situation_kind", "situation", "user", "target")
                    },
                    "image_paths": paths,
                }
            )
    summary = DatasetSummary.model_validate(
        {
            "dataset_version": DATASET_VERSION,
            "spec": spec.ref,
            "documents_sha256": docs.sha256,
            "config": cfg.settings(),
            "functions": functions,
            "counts": counts,
            "per_split": per_split,
            "splits": {s: len(dd[s]) for s in SPLITS},
            "prompt_length": _lengths(accepted),
            **extra,
        }
    )
    (stage / "README.md").write_text(_card(summary, examples, plots), encoding="utf-8")
    return summary
