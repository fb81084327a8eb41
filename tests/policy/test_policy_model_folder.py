"""A model folder from elsewhere runs no code: remote code is refused before it loads."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from medvla_policy.errors import ModelFolderError
from medvla_policy.model.model_folder import check_model_folder, verify_weights, weight_hashes

EVIL = "import pathlib\npathlib.Path({marker!r}).write_text('ran')\nclass Evil: pass\n"


def _copy(tiny_vlm: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "model"
    shutil.copytree(tiny_vlm, folder)
    return folder


def _plant(folder: Path, marker: Path, config: str = "config.json") -> None:
    (folder / "evil.py").write_text(EVIL.format(marker=str(marker)))
    data = json.loads((folder / config).read_text())
    data["auto_map"] = {"AutoModelForImageTextToText": "evil.Evil", "AutoConfig": "evil.Evil"}
    (folder / config).write_text(json.dumps(data))


def test_our_own_tiny_folder_passes(tiny_vlm: Path) -> None:
    assert check_model_folder(tiny_vlm) == tiny_vlm


@pytest.mark.parametrize("config", ["config.json", "tokenizer_config.json"])
def test_an_auto_map_to_the_folders_code_is_refused_and_nothing_runs(
    tiny_vlm: Path, tmp_path: Path, config: str
) -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.model.hf_processor import load_processor

    folder = _copy(tiny_vlm, tmp_path)
    marker = tmp_path / "ran.txt"
    _plant(folder, marker, config)
    with pytest.raises(ModelFolderError, match=r"evil\.py"):
        HFVisionLanguageProposer(model_path=folder)
    with pytest.raises(ModelFolderError, match="Python code"):
        load_processor(folder)
    (folder / "evil.py").unlink()  # the map alone, naming a module it does not ship
    with pytest.raises(ModelFolderError, match="auto_map"):
        HFVisionLanguageProposer(model_path=folder)
    assert not marker.exists()


def test_a_changed_copy_of_our_processor_code_is_refused(tiny_vlm: Path, tmp_path: Path) -> None:
    folder = _copy(tiny_vlm, tmp_path)
    code = folder / "processing_image_only.py"
    code.write_text(code.read_text() + "\nimport os  # planted\n")
    with pytest.raises(ModelFolderError, match=r"processing_image_only\.py"):
        check_model_folder(folder)


def test_hostile_configs_get_a_clear_error(tiny_vlm: Path, tmp_path: Path) -> None:
    folder = _copy(tiny_vlm, tmp_path)
    (folder / "config.json").write_bytes(b"[" * 100_000 + b"]" * 100_000)
    with pytest.raises(ModelFolderError, match="not readable JSON"):
        check_model_folder(folder)
    (folder / "config.json").write_bytes(b'{"model_type": "\xff"}')
    with pytest.raises(ModelFolderError, match="not readable JSON"):
        check_model_folder(folder)


def test_weights_are_checked_against_the_recorded_hashes(tiny_vlm: Path, tmp_path: Path) -> None:
    folder = _copy(tiny_vlm, tmp_path)
    recorded = weight_hashes(folder)
    assert set(recorded) == {"model.safetensors"} and len(recorded["model.safetensors"]) == 64
    verify_weights(folder, recorded)
    with pytest.raises(ModelFolderError, match="records no weight hashes"):
        verify_weights(folder, None)
    (folder / "extra.bin").write_bytes(b"planted")
    with pytest.raises(ModelFolderError, match=r"not recorded: \['extra.bin'\]"):
        verify_weights(folder, recorded)
    (folder / "extra.bin").unlink()
    with (folder / "model.safetensors").open("r+b") as fh:
        fh.seek(-1, 2)
        last = fh.read(1)
        fh.seek(-1, 2)
        fh.write(bytes([last[0] ^ 1]))
    with pytest.raises(ModelFolderError, match=r"changed since training: model\.safetensors"):
        verify_weights(folder, recorded)


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ({"kind": "medvla-trained-vlm-v0"}, "kind"),  # no longer "not ours": checked, refused
        ({"weights": {"../model.safetensors": "0" * 64}}, "weights"),
        ({"parameters": -1}, "parameters"),
    ],
)
def test_a_forged_manifest_is_refused_before_the_model_loads(
    tiny_vlm: Path, tmp_path: Path, change: dict[str, object], problem: str
) -> None:
    pytest.importorskip("transformers")
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_safety.artefact import ArtefactError

    folder = _copy(tiny_vlm, tmp_path)
    manifest = {
        "kind": "medvla-trained-vlm-v1",
        "prompt_version": "compact-v1",
        "observation": "full",
        "backbone": "qwen2.5-vl",
        "model_type": "qwen2_5_vl",
        "parameters": 10,
        "cot": True,
        "spec": {"id": "electrode-implantation-v1", "version": "1.0.0", "sha256": "0" * 64},
        "dataset": {"path": "d", "version": "v", "config_sha256": "0" * 64, "train_rows": 1},
        "train": {"learning_rate": 1e-3, "trainer": "hf", "steps": 1, "samples_seen": 1,
                  "processes": 1, "seconds": 0.0, "threads": 1},
        "weights": weight_hashes(folder),
        **change,
    }  # fmt: skip
    (folder / "medvla_model.json").write_text(json.dumps(manifest))
    with pytest.raises(ArtefactError) as caught:
        HFVisionLanguageProposer(model_path=folder, constraint="off", device="cpu")
    message = str(caught.value)
    assert "medvla_model.json is not a training manifest (medvla-trained-vlm-v1)" in message
    assert f"at {problem}" in message and "medvla-safety train" in message
