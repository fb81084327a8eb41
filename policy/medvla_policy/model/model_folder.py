"""Model folders from elsewhere run no code, and load only with the weights they were saved with.

Every loader of this package passes ``trust_remote_code=False`` to transformers, and first
calls :func:`check_model_folder`: a folder whose configs map classes to its own Python files
(``auto_map``), or that ships Python files, is refused with a clear error, never asked about on
standard input. The one exception is this project's own image-only processor
(:mod:`medvla_policy.model.processing_image_only`), which the folders it writes ship for standard
servers: a
copy byte-identical to the installed module, named by ``auto_map`` and nothing else, is
allowed; it is never executed from the folder (the loaders import the installed class).

A folder trained here carries a manifest (``medvla_model.json``) that records the sha256 of
every weight file; :func:`verify_weights` checks them before the weights load.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

from medvla_policy.errors import ModelFolderError
from medvla_safety.canonical import sha256_file
from medvla_safety.outputs.evidence.learning import ModelManifest

__all__ = [
    "CONFIG_FILES",
    "MANIFEST",
    "WEIGHT_SUFFIXES",
    "check_model_folder",
    "read_manifest",
    "trained_asking",
    "verify_weights",
    "weight_hashes",
]

#: The file a trained model folder carries beside its weights.
MANIFEST: Final = "medvla_model.json"


def read_manifest(model_dir: str | os.PathLike[str]) -> ModelManifest | None:
    """The training manifest of a model folder, or None when it has none.

    Raises:
        ArtefactError: The folder has a manifest that is unreadable, malformed or of another
            kind (a folder that claims to be trained here is never loaded unchecked).

    Example:
        >>> read_manifest("/nonexistent") is None
        True
    """
    path = Path(model_dir) / MANIFEST
    if not path.exists():
        return None
    return ModelManifest.load(path)


CONFIG_FILES = (
    "config.json",
    "generation_config.json",
    "tokenizer_config.json",
    "processor_config.json",
    "preprocessor_config.json",
    "video_preprocessor_config.json",
    "image_processor_config.json",
)
"""The configs transformers reads from a model folder, each checked for remote code."""

WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".pth", ".ckpt", ".gguf", ".h5", ".msgpack")
"""The files that hold weights (a pickle-based ``.bin`` included)."""

_CONFIG_MAX_BYTES = 16 * 1024 * 1024


def _own_code() -> tuple[str, str, frozenset[str]]:
    """The module name, sha256 and class names of this project's shipped processor code."""
    from medvla_policy.model import processing_image_only as own

    source = Path(own.__file__)
    classes = frozenset(n for n in dir(own) if isinstance(getattr(own, n), type))
    return source.stem, sha256_file(source), classes


def _auto_maps(node: Any, depth: int = 0) -> list[Any] | None:
    """Every ``auto_map`` value in a config (None: nested too deep to be one of ours)."""
    if depth > 64:
        return None
    found: list[Any] = []
    children: list[Any] = []
    if isinstance(node, Mapping):
        if "auto_map" in node:
            found.append(node["auto_map"])
        children = list(node.values())
    elif isinstance(node, list):
        children = node
    for child in children:
        more = _auto_maps(child, depth + 1)
        if more is None:
            return None
        found += more
    return found


def _names_own_code(auto_map: Any, module: str, classes: frozenset[str]) -> bool:
    if not isinstance(auto_map, Mapping) or not auto_map:
        return False
    targets = [t for v in auto_map.values() for t in (v if isinstance(v, list) else [v])]
    return all(
        isinstance(t, str)
        and t.count(".") == 1
        and t.split(".")[0] == module
        and t.split(".")[1] in classes
        for t in targets
    )


def check_model_folder(path: str | os.PathLike[str]) -> Path:
    """Refuse a model folder that would run code of its own when loaded.

    Args:
        path: The folder.

    Returns:
        The folder as a path.

    Raises:
        ModelFolderError: It is not a folder; it holds Python files; a config is unreadable,
            too large or not JSON; or a config names custom classes (``auto_map``), which
            transformers would import from the folder.

    Example:
        >>> check_model_folder("/nonexistent")
        Traceback (most recent call last):
        ...
        medvla_policy.errors.ModelFolderError: model folder /nonexistent: not a folder
    """
    folder = Path(path)
    if not folder.is_dir():
        raise ModelFolderError(str(path), "not a folder")
    module, own_sha, classes = _own_code()
    code = sorted(
        p.name
        for p in folder.iterdir()
        if p.suffix == ".py" and not (p.stem == module and sha256_file(p) == own_sha)
    )
    if code:
        raise ModelFolderError(
            str(path),
            f"it ships Python code ({', '.join(code)}); this project never runs code from a "
            "model folder: remove it, or use a folder saved with save_pretrained",
        )
    for name in CONFIG_FILES:
        config = folder / name
        if not config.is_file():
            continue
        if config.stat().st_size > _CONFIG_MAX_BYTES:
            raise ModelFolderError(str(path), f"{name} is over {_CONFIG_MAX_BYTES} bytes")
        try:
            data = json.loads(config.read_bytes().decode("utf-8"))
        except (OSError, ValueError, RecursionError) as exc:
            raise ModelFolderError(str(path), f"{name} is not readable JSON: {exc}") from None
        maps = _auto_maps(data)
        own = (folder / f"{module}.py").is_file()
        if maps is None or not all(own and _names_own_code(m, module, classes) for m in maps):
            raise ModelFolderError(
                str(path),
                f"{name} maps classes to the folder's own code (auto_map); loading it would "
                "run that code (trust_remote_code), which this project never does",
            )
    return folder


#: The learned ROI reader's file (:mod:`medvla_policy.model.roi_reader`): recorded in the
#: manifest's ``roi_reader``, not among the VLM's ``weights``.
READER_FILE: Final = "roi_reader.safetensors"


def weight_hashes(path: str | os.PathLike[str]) -> dict[str, str]:
    """The sha256 of every weight file in a model folder, by file name (sorted).

    The ROI reader's file (:data:`READER_FILE`) is not one: the manifest records it apart.
    """
    folder = Path(path)
    return {
        p.name: sha256_file(p)
        for p in sorted(folder.iterdir())
        if p.is_file() and p.name.endswith(WEIGHT_SUFFIXES) and p.name != READER_FILE
    }


def verify_weights(path: str | os.PathLike[str], recorded: Any) -> None:
    """Check a folder's weight files against the sha256 its manifest records.

    Args:
        path: The folder.
        recorded: The manifest's ``weights`` entry (file name → sha256).

    Raises:
        ModelFolderError: The manifest records no weights, a file is missing, changed, or
            not recorded (a planted shard).
    """
    if not isinstance(recorded, Mapping) or not recorded:
        raise ModelFolderError(
            str(path),
            "its manifest records no weight hashes (trained by an older version?): retrain "
            "it, or load it as a model from elsewhere by removing medvla_model.json",
        )
    found = weight_hashes(path)
    if set(found) != set(recorded):
        extra = sorted(set(found) - set(recorded))
        missing = sorted(set(recorded) - set(found))
        raise ModelFolderError(
            str(path),
            f"weight files differ from the manifest (not recorded: {extra or 'none'}; "
            f"missing: {missing or 'none'})",
        )
    changed = sorted(n for n, h in found.items() if recorded[n] != h)
    if changed:
        raise ModelFolderError(
            str(path), f"weight files changed since training: {', '.join(changed)}"
        )


def trained_asking(
    model_dir: str | os.PathLike[str],
) -> tuple[str, str, bool, str | None] | None:
    """How a model trained here is asked: ``(prompt_version, observation, roi, reader)``.

    None for a folder without a manifest. Reads the manifest (a malformed one is refused) and
    checks the weights it records, so a folder trained here loads only the weights it was
    saved with. ``roi`` is whether the set carried the ROI images (``train.roi_version``);
    ``reader`` is the sha256 of its learned ROI reader (``roi_reader``), checked against the
    file, or None without one.

    Raises:
        ModelFolderError: A malformed manifest, weights that do not match it, a reader file
            that does not match its record, or one the manifest does not record.
    """
    trained = read_manifest(model_dir)
    if trained is None:
        return None
    folder = check_model_folder(model_dir)
    verify_weights(folder, trained.weights)
    roi = bool(getattr(trained.train, "roi_version", None))
    reader, path = trained.roi_reader, folder / READER_FILE
    if reader is None and path.exists():
        raise ModelFolderError(
            str(model_dir),
            f"it holds {READER_FILE} but its manifest records no roi_reader (a planted "
            "reader?): remove the file, or retrain with --roi-reader",
        )
    if reader is not None:
        if reader.file != READER_FILE or not path.is_file():
            raise ModelFolderError(
                str(model_dir), f"its manifest names an ROI reader but {READER_FILE} is missing"
            )
        if sha256_file(path) != reader.sha256:
            raise ModelFolderError(
                str(model_dir),
                f"{READER_FILE} changed since training (its sha256 differs from the manifest's "
                "roi_reader.sha256): restore it, or retrain with --roi-reader",
            )
    sha = None if reader is None else reader.sha256
    return trained.prompt_version, trained.observation, roi, sha
