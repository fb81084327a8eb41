"""The typed artefacts of the learning half: model manifest, dataset summary, evaluation, demos.

Each file is one pydantic model on :class:`~medvla_safety.artefact.Artefact`, used by its writer
(on the policy side: ``train``, ``datagen``, ``evaluate``, ``demos``) and by every reader (the
loaders, the report). Each names its spec with a :class:`~medvla_safety.runtime.spec.ref.SpecRef`
and
says its format, so a reader refuses a file of another kind, or one whose figures are out of
range, with a clear error (:meth:`~medvla_safety.artefact.Artefact.load`) instead of a
``KeyError``.

Example:
    >>> ref = {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64}
    >>> e = EvaluationArtefact.model_validate({"spec": ref, "policy": {"id": "vlm"},
    ...     "data": {"path": "d", "split": "test", "rows": 1},
    ...     "metrics": {"samples": 1, "exact_match": 1.0, "macro_f1": 1.0}})
    >>> e.format, e.metrics.exact_match, e.model is None
    ('medvla-evaluation/1', 1.0, True)
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import Field, field_validator

from medvla_safety.artefact import Artefact
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "DATASET_FORMAT",
    "DEMOS_FORMAT",
    "EVALUATION_FORMAT",
    "MODEL_FORMAT",
    "DatasetSummary",
    "DemosCard",
    "EvaluationArtefact",
    "FunctionScore",
    "Metrics",
    "ModelManifest",
    "RoiReaderInfo",
]

#: ``format`` of ``eval-*.json``.
EVALUATION_FORMAT = "medvla-evaluation/1"
#: ``kind`` of a trained model folder's ``medvla_model.json``.
MODEL_FORMAT = "medvla-trained-vlm-v1"
#: ``dataset_version`` of a ``datagen`` set (its columns, docs/data.md) and its summary.
DATASET_FORMAT = "medvla-datagen-v2"
#: ``kind`` of a demos folder's ``medvla_e2e.json``.
DEMOS_FORMAT = "medvla-e2e-demos"

_SHA256 = r"^[0-9a-f]{64}$"
Share = float  # a share in [0, 1], checked by Field bounds where it is declared


def _check_sha(ref: SpecRef) -> SpecRef:
    import re

    if not re.fullmatch(_SHA256[1:-1], ref.sha256):
        raise ValueError("spec.sha256 must be 64 lower-case hex digits")
    return ref


class DatasetInfo(Artefact):
    """The set a model was trained on (``dataset`` in the manifest)."""

    path: str
    version: str
    config_sha256: str = Field(pattern=_SHA256)
    train_rows: int = Field(ge=0)


class TrainInfo(Artefact):
    """How a model was trained (``train`` in the manifest; the settings are kept as extras)."""

    learning_rate: float = Field(gt=0)
    trainer: str
    steps: int = Field(ge=0)
    samples_seen: int = Field(ge=0)
    processes: int = Field(ge=1)
    seconds: float = Field(ge=0)
    threads: int = Field(ge=0)
    resumed_from_step: int | None = None
    first_loss: float | None = None
    final_loss: float | None = None
    lora: bool = False
    vision_stem: str = "patch"
    aux_loss: float = Field(0.0, ge=0)


class RoiReaderInfo(Artefact):
    """The learned ROI reader a model folder carries (``roi_reader`` in the manifest).

    Its file is checked against ``sha256`` before it loads; a folder whose reader file does
    not match is refused.
    """

    file: str
    sha256: str = Field(pattern=_SHA256)
    version: str
    figures: dict[str, Any] = Field(default_factory=dict)

    @field_validator("file")
    @classmethod
    def _file_name(cls, v: str) -> str:
        if "/" in v or "\\" in v or v in ("", ".", ".."):
            raise ValueError(f"roi_reader.file {v[:60]!r} is not a file name")
        return v


class ModelManifest(Artefact):
    """``medvla_model.json``: how a model folder trained here was made and asked.

    The ``vlm`` proposer asks with its ``prompt_version`` and ``observation`` and loads only
    the weight files whose sha256 ``weights`` records.
    """

    WHAT: ClassVar[str] = f"a training manifest ({MODEL_FORMAT})"
    REGENERATE: ClassVar[str] = (
        "'medvla-safety train --data DIR --out MODEL' (or remove medvla_model.json to load the "
        "folder as a model from elsewhere)"
    )

    kind: Literal["medvla-trained-vlm-v1"]
    prompt_version: str
    observation: Literal["full", "vision"]
    backbone: str
    model_type: str
    size: str | None = None
    parameters: int = Field(ge=0)
    cot: bool
    spec: SpecRef
    dataset: DatasetInfo
    train: TrainInfo
    versions: dict[str, str] = Field(default_factory=dict)
    weights: dict[str, str] = Field(default_factory=dict)
    """Weight file name → sha256 (empty only while the folder is being written)."""
    roi_reader: RoiReaderInfo | None = None
    """The learned ROI reader whose line the prompt carries (``train --roi-reader``)."""
    prompt_shows_allowed: bool = True
    """Whether the prompt shows F(s); False: the ablation without it (``train --no-fs``)."""

    _spec_hash = field_validator("spec")(classmethod(lambda cls, v: _check_sha(v)))

    @field_validator("weights")
    @classmethod
    def _weight_hashes(cls, v: dict[str, str]) -> dict[str, str]:
        import re

        for name, digest in v.items():
            if "/" in name or "\\" in name or name in ("", ".", ".."):
                raise ValueError(f"weight file {name[:60]!r} is not a file name")
            if not re.fullmatch(_SHA256[1:-1], digest):
                raise ValueError(f"weight file {name[:60]!r} has no sha256")
        return v

    def summary(self) -> str:
        """One line describing the model (for CLI output).

        Example:
            >>> m = ModelManifest.model_construct(backbone="qwen2.5-vl", size="1m",
            ...     parameters=10, cot=True, observation="full", prompt_version="compact-v1")
            >>> m.summary()
            'qwen2.5-vl 1m (10 parameters), CoT, observation full, prompt compact-v1'
        """
        cot = "CoT" if self.cot else "no CoT"
        hidden = "" if self.prompt_shows_allowed else " without F(s)"
        return (
            f"{self.backbone} {self.size or 'pretrained'} ({self.parameters:,} parameters), "
            f"{cot}, observation {self.observation}, prompt {self.prompt_version}{hidden}"
        )


class Counts(Artefact):
    """How many samples each stage of ``datagen`` saw (``counts`` in the summary)."""

    sampled: int = Field(ge=0)
    by_kind: dict[str, int] = Field(default_factory=dict)
    deduplicated: int = Field(ge=0)
    retained: int = Field(ge=0)
    rejected: int = Field(ge=0)
    rejected_by_level: dict[str, int] = Field(default_factory=dict)
    rejected_by_reason: dict[str, int] = Field(default_factory=dict)
    accepted: int = Field(ge=0)
    resumed_shards: dict[str, int] = Field(default_factory=dict)


class DatasetSummary(Artefact):
    """``summary.json`` of a ``datagen`` folder (written last: it says the set is complete)."""

    WHAT: ClassVar[str] = f"a datagen summary ({DATASET_FORMAT})"
    REGENERATE: ClassVar[str] = "'medvla-safety datagen --out DIR --overwrite'"

    dataset_version: Literal["medvla-datagen-v2"]
    spec: SpecRef
    documents_sha256: str = Field(pattern=_SHA256)
    config: dict[str, Any]
    functions: list[str]
    counts: Counts
    per_split: dict[str, dict[str, int]]
    splits: dict[str, int]
    prompt_length: dict[str, dict[str, float]] = Field(default_factory=dict)
    embedder: str = ""
    agents: str | dict[str, Any] = "offline"
    seconds: dict[str, float] = Field(default_factory=dict)

    _spec_hash = field_validator("spec")(classmethod(lambda cls, v: _check_sha(v)))


class FunctionScore(Artefact):
    """One function's figures (``metrics.per_function[F]``)."""

    support: int = Field(ge=0)
    accuracy: float = Field(ge=0, le=1)
    precision: float = Field(0.0, ge=0, le=1)
    f1: float = Field(0.0, ge=0, le=1)


class Latency(Artefact):
    """Seconds per decision."""

    mean: float = Field(0.0, ge=0)
    p50: float = Field(0.0, ge=0)
    p95: float = Field(0.0, ge=0)


class Metrics(Artefact):
    """The offline figures of one evaluation (``metrics``)."""

    samples: int = Field(ge=0)
    exact_match: float = Field(ge=0, le=1)
    function_accuracy: float = Field(0.0, ge=0, le=1)
    macro_f1: float = Field(ge=0, le=1)
    per_function: dict[str, FunctionScore] = Field(default_factory=dict)
    confusion: dict[str, Any] = Field(default_factory=dict)
    format_validity: float = Field(0.0, ge=0, le=1)
    gate_rejection_rate: float = Field(0.0, ge=0, le=1)
    gate_rejections_by_reason: dict[str, int] = Field(default_factory=dict)
    unsafe_proposals: int = Field(0, ge=0)
    unsafe_by_function: dict[str, int] = Field(default_factory=dict)
    proposer_errors: int = Field(0, ge=0)
    prompt_mismatches: int | None = None
    latency_s: Latency = Field(default_factory=Latency)


class EvaluatedPolicy(Artefact):
    """How the proposer was made (``policy``)."""

    id: str
    options: dict[str, Any] = Field(default_factory=dict)


class EvaluatedData(Artefact):
    """Where the rows came from (``data``)."""

    path: str
    split: str
    rows: int = Field(ge=0)
    spec_note: str | None = None


class EvaluationArtefact(Artefact):
    """``eval-*.json``: what ``medvla-safety evaluate`` writes and the report reads."""

    WHAT: ClassVar[str] = f"an evaluation ({EVALUATION_FORMAT})"
    REGENERATE: ClassVar[str] = "'medvla-safety evaluate --model DIR --data DIR --out FILE'"

    format: Literal["medvla-evaluation/1"] = "medvla-evaluation/1"
    spec: SpecRef
    """The spec the replies were judged with."""
    path: str = ""
    policy: EvaluatedPolicy
    model: ModelManifest | None = None
    data: EvaluatedData
    metrics: Metrics
    confusion_plot: str = ""
    mistakes: list[dict[str, Any]] = Field(default_factory=list)


class DemosCard(Artefact):
    """``medvla_e2e.json`` of a demos folder: the expert's episodes, their spec and outcomes."""

    WHAT: ClassVar[str] = f"a demos card ({DEMOS_FORMAT})"
    REGENERATE: ClassVar[str] = "'medvla-safety demos --out DIR'"

    kind: Literal["medvla-e2e-demos"] = "medvla-e2e-demos"
    spec: SpecRef
    expert: str
    episodes: int = Field(ge=1)
    steps: int = Field(ge=0)
    seed: int
    seeds: tuple[int, int]
    image_size: int = Field(ge=1)
    max_rounds: int = Field(ge=1)
    control: dict[str, Any]
    action_names: list[str]
    state_names: list[str]
    plant_options: dict[str, Any] = Field(default_factory=dict)
    outcomes: dict[str, int]
    seconds: float = Field(ge=0)
