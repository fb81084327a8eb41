"""Training: the loss falls, the folder loads in the proposer, resume is exact, bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from medvla_policy.model.model_folder import weight_hashes
from medvla_policy.train.errors import TrainError
from medvla_policy.train.run import MANIFEST, TrainConfig, read_manifest, train


def _config(data: Path, out: Path, **kw: Any) -> TrainConfig:
    base: dict[str, Any] = {
        "data": str(data),
        "out": str(out),
        "size": "1m",
        "max_steps": 12,
        "batch_size": 4,
        "lr": 3e-3,
        "save_steps": 6,
    }
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def trained(train_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("model") / "m"
    return train(_config(train_set, out), progress=False)


@pytest.mark.slow
def test_training_lowers_the_loss_and_writes_a_manifest(trained: Any) -> None:
    losses = [loss for _, loss in trained.losses]
    assert len(losses) >= 3
    assert losses[-1] < 0.7 * losses[0]
    m = read_manifest(trained.path)
    assert m is not None and m == trained.manifest
    assert m.model_dump(mode="json") == json.loads((trained.path / MANIFEST).read_text())
    assert m.prompt_version == "compact-v1" and m.observation == "full"
    assert m.backbone == "qwen2.5-vl" and m.cot is True
    assert 500_000 < m.parameters < 2_000_000
    assert m.spec.id == "electrode-implantation-v1"
    assert m.train.steps == 12
    assert not (trained.path / ".train-work").exists()
    assert m.weights == weight_hashes(trained.path) and "model.safetensors" in m.weights


@pytest.mark.slow
def test_the_proposer_refuses_weights_its_manifest_does_not_record(
    trained: Any, tmp_path: Path
) -> None:
    import shutil

    from medvla_policy.errors import ModelFolderError
    from medvla_policy.model.hf import HFVisionLanguageProposer

    folder = tmp_path / "copy"
    shutil.copytree(trained.path, folder)
    HFVisionLanguageProposer(model_path=folder)  # as saved: loads
    with (folder / "model.safetensors").open("r+b") as fh:
        fh.seek(-1, 2)
        last = fh.read(1)
        fh.seek(-1, 2)
        fh.write(bytes([last[0] ^ 1]))
    with pytest.raises(ModelFolderError, match="changed since training"):
        HFVisionLanguageProposer(model_path=folder)


@pytest.mark.slow
def test_the_proposer_loads_the_folder_and_asks_the_training_prompt(
    trained: Any, train_set: Path
) -> None:
    import datasets

    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    row = datasets.load_from_disk(str(train_set / "dataset"))["test"][0]
    proposer = HFVisionLanguageProposer(
        model_path=trained.path, constraint="state", device="cpu", max_new_tokens=40
    )
    assert proposer.prompt_version == "compact-v1"
    reply = proposer.propose(observation_for(row, spec))
    # the prompt the proposer built is byte for byte the one the row was trained with
    assert reply.meta["prompt_sha256"] == row["prompt_sha256"]
    assert reply.error is None
    # an explicit option still wins over the manifest
    other = HFVisionLanguageProposer(
        model_path=trained.path, constraint="off", device="cpu", prompt_version="state-aware-v1"
    )
    assert other.prompt_version == "state-aware-v1"


@pytest.mark.slow
def test_resume_after_a_kill_gives_the_same_weights(train_set: Path, tmp_path: Path) -> None:
    import torch
    import transformers
    from safetensors.torch import load_file

    class Kill(transformers.TrainerCallback):  # type: ignore[misc]
        def on_step_end(self, args: Any, state: Any, control: Any, **kw: Any) -> None:
            if state.global_step == 8:
                raise KeyboardInterrupt

    cfg = _config(train_set, tmp_path / "a", max_steps=10, save_steps=5)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, progress=False, callbacks=[Kill()])
    assert (tmp_path / "a" / ".train-work" / "checkpoint-5").is_dir()
    assert read_manifest(tmp_path / "a") is None
    # other settings over the unfinished run are refused
    with pytest.raises(TrainError, match="unfinished run"):
        train(_config(train_set, tmp_path / "a", max_steps=11, save_steps=5), progress=False)
    resumed = train(cfg, progress=False)
    assert resumed.resumed_from == 5
    fresh = train(_config(train_set, tmp_path / "b", max_steps=10, save_steps=5), progress=False)
    a = load_file(str(resumed.path / "model.safetensors"))
    b = load_file(str(fresh.path / "model.safetensors"))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the resumed run reports the whole loss curve, the steps before the kill included
    assert [s for s, _ in resumed.losses] == [s for s, _ in fresh.losses]
    assert resumed.losses[0][0] < 5
    assert resumed.manifest.train.first_loss == pytest.approx(fresh.losses[0][1])


def test_bad_input_is_a_clear_error(train_set: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="not a datagen output folder"):
        train(_config(tmp_path, tmp_path / "o"), progress=False)
    with pytest.raises(TrainError, match="--pretrained"):
        train(_config(train_set, tmp_path / "o", lora=True), progress=False)
    with pytest.raises(ValueError, match="unknown backbone"):
        train(_config(train_set, tmp_path / "o2", backbone="gpt-9"), progress=False)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.txt").write_text("keep me")
    with pytest.raises(TrainError, match="not empty"):
        train(_config(train_set, tmp_path / "full"), progress=False)
    assert (tmp_path / "full" / "x.txt").read_text() == "keep me"


@pytest.mark.slow
def test_lora_fine_tune_of_a_local_checkpoint_merges_and_loads(
    trained: Any, train_set: Path, tmp_path: Path
) -> None:
    pytest.importorskip("peft")
    from safetensors.torch import load_file

    from medvla_policy.model.hf import HFVisionLanguageProposer

    result = train(
        _config(train_set, tmp_path / "lora", pretrained=str(trained.path), lora=True, lora_r=4,
                max_steps=3, lr=1e-3),
        progress=False,
    )  # fmt: skip
    m = result.manifest
    assert m.train.lora is True and m.size is None
    assert m.train.trainer == "trl"  # LoRA goes through TRL's SFTTrainer by default
    assert m.parameters == trained.manifest.parameters  # merged: no adapter weights left
    weights = load_file(str(result.path / "model.safetensors"))
    assert not any("lora" in name for name in weights)
    HFVisionLanguageProposer(model_path=result.path, constraint="off", device="cpu")
