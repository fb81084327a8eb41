"""The resume shards of a ``datagen`` run: data formats only, each checked against its manifest.

A run keeps its finished work under ``OUT/.datagen-work/`` so a killed run resumes. Nothing
there is trusted: views are stored as an Arrow IPC file of PNG bytes (never ``pickle``), rows
as JSON, and each shard's files are named with their sha256 in a manifest written last
(``shard-K.manifest.json``). A shard is reused only when its manifest parses and every file
hashes to what it says; otherwise it is made again. Every read re-checks the hash, so a file
changed after the manifest was written is refused with a clear error, not decoded.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from medvla_policy.data.errors import DatagenError
from medvla_safety.canonical import sha256_file

__all__ = [
    "MANIFEST_MAX_BYTES",
    "atomic_write",
    "read_json",
    "read_views",
    "remove",
    "shard_done",
    "views_path",
    "write_manifest",
    "write_views",
]

MANIFEST_MAX_BYTES = 64 * 1024
"""A manifest names a few files; anything larger is not one of ours."""


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def views_path(work: Path, k: int) -> Path:
    """Shard ``k``'s rendered views in a run's work folder (an Arrow IPC file)."""
    return work / "render" / f"shard-{k:05d}.views.arrow"


def manifest_path(first: Path) -> Path:
    """The manifest of the shard whose first file is ``first`` (``shard-K.manifest.json``)."""
    return first.with_name(first.name.split(".", 1)[0] + ".manifest.json")


def write_manifest(files: list[Path]) -> None:
    """Record the sha256 of a finished shard's ``files`` (all in one folder), written last."""
    body = {"files": {p.name: sha256_file(p) for p in files}}
    atomic_write(manifest_path(files[0]), (json.dumps(body, sort_keys=True) + "\n").encode())


def _manifest(first: Path) -> dict[str, str] | None:
    path = manifest_path(first)
    try:
        if path.stat().st_size > MANIFEST_MAX_BYTES:
            return None
        body = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    files = body.get("files") if isinstance(body, dict) else None
    if not isinstance(files, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in files.items()
    ):
        return None
    return files


def shard_done(files: list[Path]) -> bool:
    """True when every one of a shard's ``files`` exists and matches the shard's manifest.

    A shard that fails this (missing, half-written, changed or planted) is not reused: the
    caller removes its files and makes it again.
    """
    recorded = _manifest(files[0])
    if recorded is None or set(recorded) != {p.name for p in files}:
        return False
    try:
        return all(sha256_file(p) == recorded[p.name] for p in files)
    except OSError:
        return False


def _checked_bytes(path: Path) -> bytes:
    recorded = _manifest(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DatagenError(f"cannot read resume shard {path}: {exc}") from None
    if recorded is None or recorded.get(path.name) != hashlib.sha256(data).hexdigest():
        raise DatagenError(
            f"resume shard {path} does not match its manifest (changed since it was written); "
            "rerun with --overwrite to start again"
        )
    return data


def read_json(path: Path) -> Any:
    """A JSON shard's content, after its hash is checked against the manifest."""
    data = _checked_bytes(path)
    try:
        return json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise DatagenError(f"resume shard {path} is not valid JSON: {exc}") from None


def write_views(path: Path, images: list[list[bytes]]) -> None:
    """Store each sample's encoded views (PNG bytes) as an Arrow IPC file of one column."""
    import pyarrow as pa  # type: ignore[import-untyped]

    table = pa.table({"views": pa.array(images, type=pa.list_(pa.binary()))})
    tmp = path.with_name(path.name + ".tmp")
    with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table)
    os.replace(tmp, path)


def read_views(path: Path) -> list[list[bytes]]:
    """The views :func:`write_views` stored, after the file's hash is checked."""
    import pyarrow as pa

    data = _checked_bytes(path)
    try:
        table = pa.ipc.open_file(pa.BufferReader(data)).read_all()
        views = table.column("views").to_pylist()
    except (pa.ArrowException, KeyError, ValueError) as exc:
        raise DatagenError(f"resume shard {path} is not a views file: {exc}") from None
    if not all(isinstance(v, list) and all(isinstance(b, bytes) for b in v) for v in views):
        raise DatagenError(f"resume shard {path} holds something other than PNG bytes")
    return list(views)


def remove(files: list[Path]) -> None:
    """Delete a shard's files and manifest (before it is made again)."""
    for p in [*files, manifest_path(files[0])]:
        if p.exists():
            p.unlink()
