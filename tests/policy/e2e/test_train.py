"""Training in chunks: a resumed run is the run that was never interrupted."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from medvla_policy.e2e import train
from tests.policy.e2e.conftest import synthetic_demos


@pytest.fixture(autouse=True)
def _synthetic(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(train, "demo_arrays", lambda _: synthetic_demos(n=40, size=16))


def weights(directory: Path) -> dict[str, torch.Tensor]:
    return torch.load(directory / "model.pt", weights_only=True)


def test_a_resumed_run_continues_the_same_schedule_exactly(tmp_path: Path) -> None:
    kw = {"steps": 6, "batch_size": 8, "options": {"width": 16, "layers": 1}}
    whole = train.train_baseline("pi0", "demos", tmp_path / "whole", **kw)
    first = train.train_baseline("pi0", "demos", tmp_path / "chunked", max_seconds=0.0, **kw)
    assert first["training"]["steps_done"] == 1 and first["training"]["stopped_early"]
    again = train.train_baseline("pi0", "demos", tmp_path / "chunked", resume=True, **kw)
    t = again["training"]
    assert t["steps_done"] == 6 and not t["stopped_early"] and t["chunks"] == 2
    assert [v for _, v in t["loss_curve"]] == [v for _, v in whole["training"]["loss_curve"]]
    a, b = weights(tmp_path / "whole"), weights(tmp_path / "chunked")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_refuses_a_checkpoint_it_cannot_continue(tmp_path: Path) -> None:
    kw = {"batch_size": 8, "options": {"width": 16, "layers": 1}}
    with pytest.raises(ValueError, match="no resumable checkpoint"):
        train.train_baseline("pi0", "demos", tmp_path / "none", steps=4, resume=True, **kw)
    train.train_baseline("pi0", "demos", tmp_path / "ck", steps=4, max_seconds=0.0, **kw)
    with pytest.raises(ValueError, match="steps differ"):
        train.train_baseline("pi0", "demos", tmp_path / "ck", steps=5, resume=True, **kw)
    train.train_baseline("pi0", "demos", tmp_path / "ck", steps=4, resume=True, **kw)
    with pytest.raises(ValueError, match="nothing to resume"):
        train.train_baseline("pi0", "demos", tmp_path / "ck", steps=4, resume=True, **kw)
