"""The training set as ``train`` reads it: a split, its uniform columns, its texts, its hash."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from medvla_policy.train.errors import TrainError

__all__ = ["dataset_digest", "load_split", "texts", "uniform"]


def load_split(data: Path, split: str) -> Any:
    """One split of a ``datagen`` folder (``DATA/dataset``).

    Raises:
        TrainError: The folder is not a datagen output or has no such split.
    """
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


def uniform(rows: Any, column: str) -> str:
    """The one value ``column`` holds in every row (a mixed set is refused)."""
    values = set(rows.unique(column))
    if len(values) != 1:
        raise TrainError(f"the set mixes {column} values {sorted(values)}; train on one")
    return str(values.pop())


def texts(rows: Any, cot: bool) -> list[str]:
    """The texts a from-scratch tokenizer is trained on: prompts and completions."""
    from medvla_policy.model.tiny import corpus
    from medvla_policy.train.encode import completion

    out = list(corpus(n=16))
    seen: set[str] = set()
    for row in rows.select_columns(["system", "user", "target", "function", "answer"]):
        if row["system"] not in seen:
            seen.add(row["system"])
            out.append(row["system"])
        out += [row["user"], completion(row, cot=cot)]
    return out


def dataset_digest(path: Path) -> str:
    """sha256 over a saved dataset's JSON configs (names and bytes)."""
    h = hashlib.sha256()
    for p in sorted(path.glob("*.json")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()
