"""Every backbone trains tiny here, saves, is served by the Hugging Face proposer, and its
proposal goes through the gate."""

from __future__ import annotations

from pathlib import Path

import pytest

from medvla_policy.train.backbones import BACKBONES
from medvla_policy.train.run import TrainConfig, train


@pytest.mark.slow
@pytest.mark.parametrize("backbone", sorted(set(BACKBONES) - {"qwen2.5-vl"}))
def test_backbone_trains_saves_and_proposes(backbone: str, train_set: Path, tmp_path: Path) -> None:
    import datasets

    from medvla_policy.evaluate import judge, observation_for
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_safety.runtime.gate import Gate, quiet_gate_log
    from medvla_safety.runtime.spec import load_spec

    config = TrainConfig(
        data=str(train_set), out=str(tmp_path / backbone), backbone=backbone, size="1m",
        max_steps=3, batch_size=2, max_samples=8, lr=3e-3,
    )  # fmt: skip
    result = train(config, progress=False)
    losses = [loss for _, loss in result.losses]
    assert losses and all(loss == loss for loss in losses)  # finite, logged
    assert result.manifest.model_type == BACKBONES[backbone].model_type
    # the default budget lets the grammar finish the triplet
    proposer = HFVisionLanguageProposer(model_path=result.path, constraint="state", device="cpu")
    spec = load_spec("electrode-implantation-v1")
    row = datasets.load_from_disk(str(train_set / "dataset"))["test"][0]
    obs = observation_for(row, spec)
    reply = proposer.propose(obs)
    assert reply.error is None, reply.error
    assert reply.meta["prompt_sha256"] == row["prompt_sha256"]
    assert reply.meta["prompt_tokens"] > 8 + 2 * 4  # the text and both views' image tokens
    with quiet_gate_log():
        gate = Gate.from_spec(spec, allow_unverified=True)
    record = judge(str(row["id"]), str(row["label"]), reply.raw, obs.state, obs.allowed, gate)
    # constrained to F(s): a well-formed triplet the gate lets execute in the row's state
    assert record.function in obs.allowed, reply.raw
    assert record.gate_allowed, record.gate_reasons
