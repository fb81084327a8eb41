"""Training data from the spec and the simulator: the paper's multi-agent pipeline (II-C).

``medvla-safety datagen`` runs :func:`generate`; each stage sits behind a small protocol so a
user can swap it (:class:`Stages`):

1. situations (:mod:`medvla_policy.data.situations`) rendered in the MuJoCo plant
   (:mod:`medvla_policy.data.render`);
2. the Human Agent (:mod:`medvla_policy.data.human`);
3. dedup with embeddings and FAISS (:mod:`medvla_policy.data.dedup`);
4. the Robot Agent (:mod:`medvla_policy.data.robot`);
5. the Verification Agent (:mod:`medvla_policy.data.verify`);
6. the dataset, its card and summary (:mod:`medvla_policy.data.dataset`).

The run itself: the settings (:mod:`medvla_policy.data.config`), the stage workers that run in
worker processes (:mod:`medvla_policy.data.workers`) and the shards, resume and publishing
(:mod:`medvla_policy.data.pipeline`).

The task documents the agents read sit beside the spec (:mod:`medvla_policy.data.documents`). The
dataset's columns are documented in docs/data.md. Importing this package imports none of
datasets, faiss, torch or mujoco.
"""

from __future__ import annotations

from medvla_policy.data.documents import TaskDocuments, load_task_documents
from medvla_policy.data.errors import DatagenError
from medvla_policy.data.pipeline import (
    DATASET_VERSION,
    DatagenConfig,
    DatagenResult,
    Stages,
    generate,
)

__all__ = [
    "DATASET_VERSION",
    "DatagenConfig",
    "DatagenError",
    "DatagenResult",
    "Stages",
    "TaskDocuments",
    "generate",
    "load_task_documents",
]
