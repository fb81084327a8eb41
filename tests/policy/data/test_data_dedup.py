"""Dedup drops exact and near duplicates, keeps distinct ones, and no split shares a near
duplicate with another."""

from __future__ import annotations

import json
from typing import Any

from medvla_policy.data.dedup import dedup, pair_embeddings
from medvla_safety.runtime.spec import load_spec
from tests.policy.data.conftest import MISALIGNED

SPEC = load_spec("electrode-implantation-v1")
BASE = MISALIGNED


def test_exact_and_near_duplicates_go_distinct_samples_stay(embedder: Any) -> None:
    texts = [
        "Insert the needle through the electrode hole.",
        "Insert the needle through the electrode hole.",  # exact duplicate of 0
        "Insert the needle through the electrode hole",  # near duplicate of 0
        "What should the robot do next?",  # another instruction
        "Insert the needle through the electrode hole.",  # same text, far state
    ]
    states = [BASE, BASE, dict(BASE, err_x_um=40.2), BASE, dict(BASE, exposure=0.9, focus=0.1)]
    vectors = pair_embeddings(embedder, SPEC, texts, states)
    kept, dropped = dedup(vectors, ["ALIGN_NEEDLE"] * 5, 0.98)
    assert kept == [0, 3, 4]
    assert dropped[1][0] == 0 and dropped[1][1] > 0.999
    assert dropped[2][0] == 0
    # the same input with another label is never a duplicate (a near-miss beside its neighbour)
    kept, _ = dedup(vectors, ["ALIGN_NEEDLE", "INSERT", "ALIGN_NEEDLE", "A", "B"], 0.98)
    assert kept == [0, 1, 3, 4]


def test_no_split_shares_a_near_duplicate(small_set: Any, embedder: Any) -> None:
    import datasets
    import numpy as np

    dd = datasets.load_from_disk(str(small_set.out / "dataset"))
    threshold = small_set.summary.config["dedup_threshold"]
    emb = {}
    for split in ("train", "test", "validation"):
        d = dd[split]
        emb[split] = (
            pair_embeddings(embedder, SPEC, d["instruction"], [json.loads(s) for s in d["state"]]),
            d["label"],
        )
    for other in ("test", "validation"):
        a, la = emb["train"]
        b, lb = emb[other]
        sims = b @ a.T
        same = np.array([[x == y for y in la] for x in lb])
        assert not (sims[same] >= threshold).any()
