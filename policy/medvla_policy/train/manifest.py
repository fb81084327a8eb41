"""A trained model folder's manifest, ``medvla_model.json``: written last, read by every loader.

The file is :class:`medvla_safety.outputs.evidence.learning.ModelManifest`; :func:`manifest_for`
makes it at
the end of a run, :func:`read_manifest` reads it (the ``vlm`` proposer, ``evaluate``, the
report through the evaluation it is copied into).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any, Final

from medvla_policy.model.model_folder import MANIFEST, read_manifest
from medvla_policy.train.config import TrainConfig
from medvla_policy.train.data import dataset_digest
from medvla_safety.outputs.evidence.learning import MODEL_FORMAT, ModelManifest
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = ["MANIFEST", "MANIFEST_KIND", "manifest_for", "manifest_summary", "read_manifest"]

#: Its ``kind`` field.
MANIFEST_KIND: Final = MODEL_FORMAT


def manifest_for(
    config: TrainConfig,
    rows: Any,
    model: Any,
    *,
    prompt_version: str,
    observation: str,
    run: dict[str, Any],
    versions: dict[str, str],
) -> ModelManifest:
    """The manifest of a finished run (its ``weights`` are added once they are saved).

    Args:
        config: The run's settings.
        rows: The training rows (their first row names the spec and the dataset version).
        model: The trained model.
        prompt_version: The set's prompt version.
        observation: The set's observation mode.
        run: What the run did (trainer, steps, seconds, losses ...).
        versions: torch's and transformers' versions.
    """
    first = rows[0]
    data = Path(config.data)
    return ModelManifest.model_validate(
        {
            "kind": MANIFEST_KIND,
            "prompt_version": prompt_version,
            "observation": observation,
            "backbone": config.backbone,
            "model_type": model.config.model_type,
            "size": None if config.pretrained else config.size,
            "parameters": sum(p.numel() for p in model.parameters()),
            "cot": config.cot,
            "prompt_shows_allowed": config.show_allowed,
            "spec": SpecRef(first["spec_id"], first["spec_version"], first["spec_sha256"]),
            "dataset": {
                "path": str(data),
                "version": first["dataset_version"],
                "config_sha256": dataset_digest(data / "dataset"),
                "train_rows": len(rows),
            },
            "train": {
                **{k: v for k, v in asdict(config).items() if k not in ("data", "out")},
                "learning_rate": config.learning_rate(),
                **run,
            },
            "versions": versions,
        }
    )


def manifest_summary(manifest: ModelManifest) -> str:
    """One line describing a trained model (for CLI output; :meth:`ModelManifest.summary`)."""
    return manifest.summary()
