"""Issue 25: the learned ROI reader's estimate reaches the language half as one prompt line.

``train --roi-reader`` trains the reader, then the VLM on prompts carrying its line; the
``vlm`` proposer computes the same line from the same images at serving time; the reader's
file is verified like the weights; a camera fault reads ``unreadable``, never a number.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

UNREADABLE_LINE = "roi reading: unreadable"


def _rows(data: Path, split: str = "train") -> list[Any]:
    import datasets

    return list(datasets.load_from_disk(str(data / "dataset"))[split])


@pytest.fixture(scope="module")
def reader_model(roi_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reader") / "m"
    res = CliRunner().invoke(
        app,
        ["train", "--data", str(roi_set), "--out", str(out), "--size", "1m", "--no-cot",
         "--max-steps", "2", "--batch-size", "4", "--lr", "3e-3", "--image-px", "64",
         "--roi-reader", "--roi-reader-epochs", "1", "--threads", "1", "--format", "json"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def cot_reader_model(
    roi_set: Path, reader_model: Path, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    """The same reader (reused), a VLM trained with reasoning: its replies open with the reading."""
    out = tmp_path_factory.mktemp("reader-cot") / "m"
    res = CliRunner().invoke(
        app,
        ["train", "--data", str(roi_set), "--out", str(out), "--size", "1m", "--cot",
         "--max-steps", "2", "--batch-size", "4", "--lr", "3e-3", "--image-px", "64",
         "--roi-reader", "--roi-reader-from", str(reader_model), "--threads", "1",
         "--format", "json"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def _proposer(path: Path, **options: Any) -> Any:
    from medvla_policy.model.hf import HFVisionLanguageProposer

    options = {"constraint": "off", "max_new_tokens": 4, **options}
    return HFVisionLanguageProposer(model_path=path, device="cpu", **options)


def test_the_manifest_records_the_reader_apart_from_the_weights(reader_model: Path) -> None:
    import hashlib

    from medvla_policy.model.model_folder import read_manifest
    from medvla_policy.prompt import READER_PROMPT_VERSION

    m = read_manifest(reader_model)
    assert m is not None and m.roi_reader is not None
    assert m.prompt_version == READER_PROMPT_VERSION
    data = (reader_model / m.roi_reader.file).read_bytes()
    assert m.roi_reader.sha256 == hashlib.sha256(data).hexdigest()
    assert m.roi_reader.file not in m.weights and "model.safetensors" in m.weights
    assert m.roi_reader.figures["rows"] > 0


def test_serving_asks_each_row_with_the_line_and_prompt_it_was_trained_on(
    roi_set: Path, reader_model: Path, tmp_path: Path
) -> None:
    from medvla_policy.evaluate import observation_for
    from medvla_safety.runtime.spec import load_spec

    trained = json.loads((reader_model / "roi_readings.json").read_text())["rows"]
    rows = _rows(roi_set)
    assert set(trained) == {str(r["id"]) for r in rows}
    proposer = _proposer(reader_model)
    spec = load_spec("electrode-implantation-v1")
    lines = set()
    for row in rows:
        reply = proposer.propose(observation_for(row, spec))
        assert reply.error is None, reply.error
        line = reply.meta["roi_reading"]
        assert line == trained[row["id"]]["reading"]
        assert reply.meta["prompt_sha256"] == trained[row["id"]]["prompt_sha256"]
        lines.add(line)
    readable = [line for line in lines if line != UNREADABLE_LINE]
    assert readable  # numbers, where the ROI is readable, and the spec's words for them
    assert all("err_x_um = " in line and "needle is" in line for line in readable)
    # evaluate (the CLI) checks every served prompt against the row's with that line
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(
        app,
        ["evaluate", "--data", str(roi_set), "--model", str(reader_model), "--split", "train",
         "--option", "constraint=off", "--option", "max_new_tokens=4", "--out", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    metrics = json.loads(out.read_text())["metrics"]
    assert metrics["prompt_mismatches"] == 0 and metrics["proposer_errors"] == 0
    assert metrics["roi_reader"]["unreadable"] == sum(
        t["reading"] == UNREADABLE_LINE for t in trained.values()
    )


def test_a_camera_fault_reads_unreadable_never_a_number(roi_set: Path, reader_model: Path) -> None:
    import dataclasses

    import numpy as np

    from medvla_policy.evaluate import observation_for
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    proposer = _proposer(reader_model)
    rows = _rows(roi_set)
    down = [r for r in rows if not json.loads(r["state"])["camera_ok"]]
    up = next(r for r in rows if json.loads(r["state"])["camera_ok"])
    assert down, "the fixture set has camera faults"
    for row in down:
        reply = proposer.propose(observation_for(row, spec))
        assert reply.meta["roi_reading"] == UNREADABLE_LINE
    obs = observation_for(up, spec)
    assert proposer.propose(obs).meta["roi_reading"] != UNREADABLE_LINE
    views, roi = obs.images[:2], obs.images[2:]
    # the plant's views at twice the training side read the same (box-averaged down)
    double = [np.repeat(np.repeat(v, 2, axis=0), 2, axis=1) for v in views]
    big = proposer.propose(dataclasses.replace(obs, images=(*double, *roi)))
    assert big.meta["roi_reading"] == proposer.propose(obs).meta["roi_reading"]
    odd = [v[:-1] for v in views]  # a view of another size: not read
    assert (
        proposer.propose(dataclasses.replace(obs, images=(*odd, *roi))).meta["roi_reading"]
        == UNREADABLE_LINE
    )
    rng = np.random.default_rng(0)
    noisy = [np.clip(a + rng.normal(0, 40, a.shape), 0, 255).astype(np.uint8) for a in roi]
    for faulty in ([np.zeros_like(a) for a in roi], noisy):  # black, noisy; camera_ok true
        shown = dataclasses.replace(obs, images=(*views, *faulty))
        reply = proposer.propose(shown)
        assert reply.meta["roi_reading"] == UNREADABLE_LINE
        prompt, _ = proposer.prompt_inputs(shown)
        assert UNREADABLE_LINE in prompt.user.splitlines()


def test_a_tampered_missing_or_planted_reader_is_refused(
    roi_set: Path, reader_model: Path, tmp_path: Path
) -> None:
    from medvla_policy.errors import ModelFolderError
    from medvla_policy.model.model_folder import READER_FILE

    tampered = tmp_path / "tampered"
    shutil.copytree(reader_model, tampered)
    data = bytearray((tampered / READER_FILE).read_bytes())
    data[-1] ^= 0x01
    (tampered / READER_FILE).write_bytes(bytes(data))
    with pytest.raises(ModelFolderError, match=r"roi_reader\.sha256"):
        _proposer(tampered)
    res = CliRunner().invoke(app, ["evaluate", "--data", str(roi_set), "--model", str(tampered)])
    assert res.exit_code != 0 and "roi_reader.sha256" in res.output
    missing = tmp_path / "missing"
    shutil.copytree(reader_model, missing)
    (missing / READER_FILE).unlink()
    with pytest.raises(ModelFolderError, match="missing"):
        _proposer(missing)
    planted = tmp_path / "planted"
    shutil.copytree(reader_model, planted)
    manifest = json.loads((planted / "medvla_model.json").read_text())
    manifest.pop("roi_reader")
    (planted / "medvla_model.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFolderError, match="records no roi_reader"):
        _proposer(planted)


def test_the_prompt_version_keeps_reader_and_plain_models_apart(
    roi_set: Path, reader_model: Path, tmp_path: Path
) -> None:
    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.model_folder import READER_FILE
    from medvla_policy.prompt import COMPACT_PROMPT_VERSION, READER_PROMPT_VERSION
    from medvla_safety.runtime.spec import load_spec

    obs = observation_for(_rows(roi_set)[0], load_spec("electrode-implantation-v1"))
    # a reader model asked without its line, with the plain compact prompt: refused
    reply = _proposer(reader_model, prompt_version=COMPACT_PROMPT_VERSION).propose(obs)
    assert reply.error is not None and "reader" in reply.error
    # a model trained without the line (no reader, compact-v1) asked with it: refused
    plain = tmp_path / "plain"
    shutil.copytree(reader_model, plain)
    (plain / READER_FILE).unlink()
    manifest = json.loads((plain / "medvla_model.json").read_text())
    manifest.pop("roi_reader")
    manifest["prompt_version"] = COMPACT_PROMPT_VERSION
    (plain / "medvla_model.json").write_text(json.dumps(manifest))
    assert _proposer(plain).propose(obs).error is None
    assert "roi_reading" not in _proposer(plain).propose(obs).meta
    reply = _proposer(plain, prompt_version=READER_PROMPT_VERSION).propose(obs)
    assert reply.error is not None and "reader" in reply.error


def test_the_reader_trains_deterministically_and_reloads_exactly(
    roi_set: Path, tmp_path: Path
) -> None:
    import numpy as np

    from medvla_policy.model.roi_reader import load_reader, train_reader

    rows = _rows(roi_set)
    a = train_reader(rows, seed=3, epochs=1)
    b = train_reader(rows, seed=3, epochs=1)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    sha = a.save(tmp_path / "a")
    assert sha == b.save(tmp_path / "b")  # same seed, same bytes
    again = load_reader(tmp_path / "a", sha)
    row = next(r for r in rows if json.loads(r["state"])["camera_ok"])
    images = [np.asarray(im.convert("RGB")) for im in row["images"]]
    assert again.estimate(images) == a.estimate(images)


def test_the_reader_is_refused_on_a_set_without_the_roi(train_set: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app,
        ["train", "--data", str(train_set), "--out", str(tmp_path / "m"), "--max-steps", "1",
         "--roi-reader"],
    )  # fmt: skip
    assert res.exit_code == 64
    assert "--roi-reader reads the ROI images" in " ".join(res.output.split())
    assert not (tmp_path / "m").exists()


def test_a_reader_is_reused_only_from_a_model_of_the_same_split(
    roi_set: Path, reader_model: Path, tmp_path: Path
) -> None:
    from medvla_policy.model.model_folder import read_manifest

    base = ["train", "--data", str(roi_set), "--size", "1m", "--no-cot", "--max-steps", "1",
            "--batch-size", "4", "--image-px", "64", "--roi-reader", "--threads", "1"]  # fmt: skip
    res = CliRunner().invoke(
        app, [*base, "--out", str(tmp_path / "a"), "--roi-reader-from", str(reader_model)]
    )
    assert res.exit_code == 0, res.output
    again, first = read_manifest(tmp_path / "a"), read_manifest(reader_model)
    assert again is not None and first is not None
    assert again.roi_reader is not None and first.roi_reader is not None
    assert again.roi_reader.sha256 == first.roi_reader.sha256
    readings = json.loads((tmp_path / "a" / "roi_readings.json").read_text())
    assert readings == json.loads((reader_model / "roi_readings.json").read_text())
    res = CliRunner().invoke(
        app, [*base, "--out", str(tmp_path / "b"), "--roi-reader-from", str(tmp_path)]
    )
    assert res.exit_code == 64
    assert "not a model folder with an ROI reader" in " ".join(res.output.split())


def test_a_cot_reply_quotes_exactly_the_readers_digits(
    roi_set: Path, cot_reader_model: Path, tmp_path: Path
) -> None:
    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.roi_reading import VIEW_WORDS, parse_reading, readout_prefix
    from medvla_policy.readout_score import quoted_offsets
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    proposer = _proposer(cot_reader_model)
    readable = 0
    for row in _rows(roi_set):
        reply = proposer.propose(observation_for(row, spec))
        assert reply.error is None, reply.error
        line = reply.meta["roi_reading"]
        estimate = parse_reading(line)
        if estimate is None:  # unreadable: nothing forced, the model writes its whole reply
            assert "forced_opening" not in reply.meta
            continue
        readable += 1
        opening = readout_prefix(line)
        assert opening is not None and reply.meta["forced_opening"] == opening
        verdict = opening.removesuffix(";").rsplit("; ", 1)[-1]
        assert verdict in VIEW_WORDS and f", {verdict}" in line  # the line's deciding word
        assert reply.raw.startswith(opening) and len(reply.raw) > len(opening)
        assert quoted_offsets(reply.raw) == (estimate["err_x_um"], estimate["err_y_um"])
    assert readable > 0
    # evaluate's readout is then the reader's reading, on every readable row
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(
        app,
        ["evaluate", "--data", str(roi_set), "--model", str(cot_reader_model), "--split",
         "train", "--option", "constraint=off", "--option", "max_new_tokens=4", "--out", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    metrics = json.loads(out.read_text())["metrics"]
    assert metrics["prompt_mismatches"] == 0
    assert metrics["readout"]["pooled"]["n"] == 2 * readable
    assert metrics["readout"]["pooled"] == metrics["roi_reader"]["pooled"]


def test_the_forced_opening_is_the_trained_completions_first_tokens(
    roi_set: Path, cot_reader_model: Path
) -> None:
    from transformers import AutoTokenizer

    from medvla_policy.model.appended import text_tokens
    from medvla_policy.model.roi_reading import quote_reading, readout_prefix

    tok = AutoTokenizer.from_pretrained(str(cot_reader_model))
    trained = json.loads((cot_reader_model / "roi_readings.json").read_text())["rows"]
    opened = 0
    for row in _rows(roi_set):
        line = trained[row["id"]]["reading"]
        opening = readout_prefix(line)
        if opening is None:
            continue
        ids = text_tokens(tok, opening)
        assert text_tokens(tok, quote_reading(row["target"], line))[: len(ids)] == ids
        opened += 1
    assert opened > 0


def test_the_grammar_accepts_the_forced_opening(roi_set: Path, cot_reader_model: Path) -> None:
    from medvla_policy.evaluate import observation_for
    from medvla_safety.runtime.gate.proposal import Proposal
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    row = next(r for r in _rows(roi_set) if json.loads(r["state"])["camera_ok"])
    for speculative in ("auto", "off"):
        proposer = _proposer(
            cot_reader_model, constraint="state", max_new_tokens=None, speculative=speculative
        )
        reply = proposer.propose(observation_for(row, spec))
        assert "forced_opening" in reply.meta, reply.meta
        assert reply.raw.startswith(reply.meta["forced_opening"])
        assert reply.error is None and isinstance(reply.parsed, Proposal), (reply.error, reply.raw)


def test_a_reader_model_without_reasoning_is_not_forced(roi_set: Path, reader_model: Path) -> None:
    from medvla_policy.evaluate import observation_for
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    proposer = _proposer(reader_model)
    replies = [proposer.propose(observation_for(row, spec)) for row in _rows(roi_set)]
    assert any(r.meta["roi_reading"] != UNREADABLE_LINE for r in replies)
    assert all("forced_opening" not in r.meta for r in replies)


def test_a_model_with_an_older_reader_or_prompt_is_refused_clearly(
    cot_reader_model: Path, tmp_path: Path
) -> None:
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from medvla_policy.errors import ModelFolderError, ProposerOptionError
    from medvla_policy.model.model_folder import READER_FILE
    from medvla_safety.canonical import sha256_file

    old = tmp_path / "old-reader"
    shutil.copytree(cot_reader_model, old)
    path = old / READER_FILE
    with safe_open(str(path), framework="pt") as fh:
        info = json.loads((fh.metadata() or {})["info"])
    info["version"] = "roi-reader-v1"  # the reader before it read needles beyond the ROI
    save_file(load_file(str(path)), str(path), metadata={"info": json.dumps(info)})
    manifest = json.loads((old / "medvla_model.json").read_text())
    manifest["roi_reader"]["sha256"] = sha256_file(path)
    (old / "medvla_model.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFolderError, match=r"'roi-reader-v1'.*retrain"):
        _proposer(old)
    older = tmp_path / "old-prompt"
    shutil.copytree(cot_reader_model, older)
    manifest = json.loads((older / "medvla_model.json").read_text())
    manifest["prompt_version"] = "compact-roi-reader-v4"  # every word forced, offsets after
    (older / "medvla_model.json").write_text(json.dumps(manifest))
    with pytest.raises(
        ProposerOptionError, match=r"'compact-roi-reader-v4' is not served.*retrain"
    ):
        _proposer(older)
