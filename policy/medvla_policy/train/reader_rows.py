"""``train --roi-reader``: train the learned ROI reader first, then give the VLM its line.

The reader (:mod:`medvla_policy.model.roi_reader`) is trained on the training rows' ROI images
and states; then every training row's prompt gets the reader's line for that row
(:func:`~medvla_policy.model.roi_reading.row_with_reading`: the prompt version
:data:`~medvla_policy.prompt.READER_PROMPT_VERSION`, the user text, its hash, and a target that
opens with the reading), so the VLM learns on exactly the prompts the proposer asks at serving
time.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from medvla_policy.train.errors import TrainError

if TYPE_CHECKING:
    from medvla_policy.model.roi_reader import RoiReaderModel
    from medvla_policy.train.config import TrainConfig

__all__ = ["READINGS_FILE", "check_reader_set", "with_reader", "write_readings"]

_REWRITTEN = ("user", "prompt_version", "prompt_sha256", "target")
#: The model folder's record of the lines the VLM was trained on: per training row id, its
#: ``reading`` and the ``prompt_sha256`` of the prompt that carried it.
READINGS_FILE = "roi_readings.json"


def check_reader_set(config: TrainConfig, roi_version: str, observation: str, prompt: str) -> None:
    """Refuse ``--roi-reader`` on a set it cannot read.

    Raises:
        TrainError: The set has no ROI images, is not in vision mode, or is not compact.
    """
    from medvla_policy.prompt import COMPACT_PROMPT_VERSION

    if not config.roi_reader:
        return
    if not roi_version or observation != "vision" or prompt != COMPACT_PROMPT_VERSION:
        raise TrainError(
            "--roi-reader reads the ROI images of a vision-mode compact set: train on a set made "
            f"with datagen --observation vision --roi (this one: observation {observation}, "
            f"prompt {prompt}, ROI {roi_version or 'none'})"
        )


def with_reader(
    config: TrainConfig, rows: Any
) -> tuple[RoiReaderModel, Any, dict[str, dict[str, str]]]:
    """Train the reader on ``rows``; the rows with its line in their prompts and targets.

    Returns:
        The reader, the rows (the same rows, with the rewritten columns in memory) and, per
        row id, its ``reading`` and ``prompt_sha256`` (:data:`READINGS_FILE`).
    """
    from medvla_policy.model.roi_reader import train_reader
    from medvla_policy.model.roi_reading import reading_limits, row_reading, row_with_reading
    from medvla_safety.runtime.spec import load_spec

    if config.roi_reader_from is not None:
        reader = _reused_reader(config, rows)
    else:
        try:
            reader = train_reader(rows, seed=config.seed, epochs=config.roi_reader_epochs)
        except ValueError as exc:
            raise TrainError(f"--roi-reader: {exc}") from None
    limits = reading_limits(load_spec(str(rows[0]["spec_id"])))
    columns: dict[str, list[str]] = {k: [] for k in _REWRITTEN}
    readings: dict[str, dict[str, str]] = {}
    for row in rows:
        line = row_reading(reader, row, limits)
        texts = row_with_reading(row, line, shows_allowed=config.show_allowed)
        for key in _REWRITTEN:
            columns[key].append(texts[key])
        readings[str(row["id"])] = {"reading": line, "prompt_sha256": texts["prompt_sha256"]}
    out = rows.remove_columns(list(_REWRITTEN))
    for key in _REWRITTEN:
        out = out.add_column(key, columns[key])
    return reader, out, readings


def _reused_reader(config: TrainConfig, rows: Any) -> RoiReaderModel:
    """The reader of ``--roi-reader-from``: trained on this very training split only.

    Raises:
        TrainError: The folder has no reader, or it was trained on another set or split.
    """
    from medvla_policy.model.model_folder import read_manifest
    from medvla_policy.model.roi_reader import load_reader
    from medvla_policy.train.data import dataset_digest

    source = Path(str(config.roi_reader_from))
    try:
        m = read_manifest(source)
    except Exception as exc:
        raise TrainError(f"--roi-reader-from {source}: {exc}") from None
    if m is None or m.roi_reader is None:
        raise TrainError(f"--roi-reader-from {source}: not a model folder with an ROI reader")
    same = m.dataset.config_sha256 == dataset_digest(Path(config.data) / "dataset")
    if not same or m.dataset.train_rows != len(rows):
        raise TrainError(
            f"--roi-reader-from {source}: its reader was trained on another set or split "
            f"({m.dataset.path}, {m.dataset.train_rows} rows); train one with --roi-reader"
        )
    return load_reader(source, m.roi_reader.sha256)  # the same file: the manifest's
    # train.roi_reader_from says where it came from


def write_readings(folder: Path, readings: dict[str, dict[str, str]]) -> None:
    """Write :data:`READINGS_FILE` (sorted by row id) into a model folder."""
    import json

    text = json.dumps({"rows": dict(sorted(readings.items()))}, indent=1) + "\n"
    (folder / READINGS_FILE).write_text(text, encoding="utf-8")
