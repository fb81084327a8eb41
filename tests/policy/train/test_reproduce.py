"""``reproduce`` end to end on tiny settings: every step's artefact, its wall time, the report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

runner = CliRunner()


VISION = [
    "seed0/qwen25vl-1m-cot",
    "seed0/qwen25vl-1m-nocot",
    "seed0/qwen25vl-1m-cot-nofs",  # the F(s) ablation: the first seed only
    "seed1/qwen25vl-1m-cot",
    "seed1/qwen25vl-1m-nocot",
]


def _read(path: Path) -> Any:
    return json.loads(path.read_text())


@pytest.mark.slow
def test_reproduce_trains_each_seed_in_vision_mode_and_summarises_the_seeds(tmp_path: Path) -> None:
    import torch

    torch.set_num_threads(1)
    from medvla_policy.reproduce import reproduce

    lines: list[str] = []
    result = reproduce(
        tmp_path, samples=24, epochs=0.25, trials=1, seeds=2, oracle=False, baselines=False,
        plant="fake", reader_epochs=1, image_size=64, image_px=64, jobs=1, formats=("html",),
        progress=False, say=lines.append,
    )  # fmt: skip
    saved = _read(tmp_path / "reproduce.json")
    assert saved["complete"] is True and saved["figures"] == json.loads(
        json.dumps(result["figures"])
    )
    config = _read(tmp_path / "data" / "summary.json")["config"]
    assert (config["observation"], config["vision_readout"], config["roi"]) == (
        "vision",
        True,
        True,
    )
    assert config["camera_faults"] is True and config["image_size"] == 64
    vision = saved["figures"]["vision"]
    assert vision["seeds"] == [0, 1] and list(vision["models"]) == VISION
    readers = {}
    for key, entry in vision["models"].items():
        folder = tmp_path / "models" / "vision" / key
        assert entry["path"] == f"models/vision/{key}"
        manifest = _read(folder / "medvla_model.json")
        assert manifest["observation"] == "vision" and manifest["cot"] is entry["cot"]
        assert manifest["prompt_shows_allowed"] is entry.get("shows_allowed", True)
        assert entry.get("shows_allowed", True) is not key.endswith("-nofs")
        assert manifest["train"]["seed"] == entry["seed"] == int(key[4])
        assert manifest["roi_reader"]["figures"]["seed"] == entry["seed"]  # the seed's own reader
        readers[key] = manifest["roi_reader"]["sha256"]
        evaluation = _read(folder / "eval-test.json")
        assert evaluation["data"]["split"] == "test"
        assert Path(evaluation["data"]["path"]) == tmp_path / "data"
        assert entry["offline"] == evaluation["metrics"]
        trials = _read(folder / "trials.json")
        assert trials["protocol"]["plant"] == "sim-roi"  # the plant whose frames carry the ROI
        assert trials["summary"]["trials"] == 1
        assert trials["policy"]["options"]["model_path"] == str(folder)
        assert entry["closed_loop"] == trials["summary"]
    # one reader per seed: its other models reuse the CoT model's, the other seed has its own
    assert readers[VISION[0]] == readers[VISION[1]] == readers[VISION[2]] != readers[VISION[3]]
    assert readers[VISION[3]] == readers[VISION[4]]
    # the summary, recomputed from the per-seed files
    for variant in ("cot", "nocot"):
        folders = [
            tmp_path / "models" / "vision" / f"seed{s}" / f"qwen25vl-1m-{variant}" for s in (0, 1)
        ]
        evals = [_read(f / "eval-test.json")["metrics"] for f in folders]
        runs = [_read(f / "trials.json")["summary"] for f in folders]
        per = [{f: x for f, x in m["per_function"].items() if x["support"] > 0} for m in evals]
        expected = {
            "exact_match": [m["exact_match"] for m in evals],
            "macro_f1": [m["macro_f1"] for m in evals],
            "worst_function_accuracy": [min(x["accuracy"] for x in p.values()) for p in per],
            "closed_loop_success": [r["success_rate"] for r in runs],
        }
        summary = vision["summary"][variant]
        assert summary["seeds"] == [0, 1]
        for figure, values in expected.items():
            want = {"values": values, "mean": pytest.approx(sum(values) / 2), "min": min(values)}
            assert summary[figure] == want, figure
        for worst, p in zip(summary["worst_functions"], per, strict=True):
            assert p[worst]["accuracy"] == min(x["accuracy"] for x in p.values())
    # the ablation beside the same seed's CoT model, not among the seeds' figures
    ablated, with_fs = (
        _read(tmp_path / "models" / "vision" / VISION[i] / "eval-test.json")["metrics"]
        for i in (2, 0)
    )
    assert vision["summary"]["fs_ablation"] == {
        "seed": 0,
        "exact_match": ablated["exact_match"],
        "exact_match_with_fs": with_fs["exact_match"],
        "effect": pytest.approx(ablated["exact_match"] - with_fs["exact_match"]),
    }
    # every step's time, and a progress line per step (the summary after the seeds)
    assert saved["seconds"].keys() == {
        "prove", "scripted", "datagen", *(f"vision-{k.replace('/', '-')}" for k in VISION),
        "report", "total",
    }  # fmt: skip
    assert all(v > 0 for v in saved["seconds"].values())
    numbered = [line.split(".")[0] for line in lines if line[:1].isdigit()]
    assert numbered == ["1/5", "2/5", "3/5", "4/5", "4/5", "4/5", "4/5", "4/5", "5/5"]
    assert sum(line.startswith("  seeds 0, 1, ") for line in lines) == 2
    assert sum(line.startswith("  seed 0, cot without F(s): EM ") for line in lines) == 1


def test_the_seed_summary_is_the_mean_and_minimum_of_each_seeds_figures() -> None:
    from medvla_policy.reproduce.models import seed_summary

    def entry(seed: int, cot: bool, em: float, per: dict[str, tuple[int, float]], ok: float) -> Any:
        functions = {f: {"support": n, "accuracy": a} for f, (n, a) in per.items()}
        offline = {"exact_match": em, "macro_f1": em - 0.01, "per_function": functions}
        return {"seed": seed, "cot": cot, "offline": offline, "closed_loop": {"success_rate": ok}}

    models = {
        "seed3/cot": entry(3, True, 0.9, {"A": (4, 0.5), "B": (0, 0.0), "C": (2, 1.0)}, 0.97),
        "seed3/nocot": entry(3, False, 0.8, {"A": (4, 0.75)}, 0.5),
        "seed4/cot": entry(4, True, 0.96, {"A": (4, 1.0), "C": (2, 0.25)}, 1.0),
        "seed5/cot": entry(5, True, 0.93, {"A": (4, 0.75), "C": (2, 0.75)}, 0.9),
    }
    summary = seed_summary(models)
    cot = summary["cot"]
    assert cot["seeds"] == [3, 4, 5] and summary["nocot"]["seeds"] == [3]
    assert cot["exact_match"] == {
        "values": [0.9, 0.96, 0.93],
        "mean": pytest.approx(0.93),
        "min": 0.9,
    }
    assert cot["macro_f1"]["min"] == pytest.approx(0.89)
    # the worst function among those with rows: B (no rows, accuracy 0) does not count
    assert cot["worst_function_accuracy"] == {
        "values": [0.5, 0.25, 0.75], "mean": pytest.approx(0.5), "min": 0.25,
    }  # fmt: skip
    assert cot["worst_functions"] == ["A", "C", "A"]
    assert cot["closed_loop_success"]["mean"] == pytest.approx((0.97 + 1.0 + 0.9) / 3)
    assert cot["closed_loop_success"]["min"] == 0.9
    assert summary["nocot"]["worst_function_accuracy"]["min"] == 0.75


@pytest.mark.slow
def test_reproduce_runs_every_step_and_the_report_shows_the_oracle_and_baselines(
    tmp_path: Path,
) -> None:
    import torch

    torch.set_num_threads(1)
    from medvla_policy.reproduce import reproduce
    from medvla_safety.outputs.report.content import report_content

    lines: list[str] = []
    result = reproduce(
        tmp_path, samples=40, epochs=0.25, trials=1, variants=(True,), fs_ablation=False,
        plant="fake",
        reader_epochs=1, image_size=64, image_px=64, jobs=1, backbones=("qwen2.5-vl", "internvl"),
        episodes=1, baseline_steps={"pi0": 2, "openvla": 2}, formats=("html",), progress=False,
        say=lines.append,
    )  # fmt: skip
    # every step's artefact
    for path in (
        "proof.json",
        "certificate.json",
        "trials.json",
        "data",
        "models/vision/seed0/qwen25vl-1m-cot/eval-test.json",
        "models/vision/seed0/qwen25vl-1m-cot/trials.json",
        "data-full",
        "models/oracle/qwen25vl-1m-cot/medvla_model.json",
        "models/oracle/qwen25vl-1m-cot/eval-test.json",
        "models/oracle/qwen25vl-1m-cot/trials.json",
        "models/oracle/internvl-1m-cot/eval-test.json",
        "models/oracle/internvl-1m-cot/trials.json",
        "baselines/demos/medvla_e2e.json",
        "baselines/pi0/medvla_e2e.json",
        "baselines/openvla/medvla_e2e.json",
        "report/report.html",
    ):
        assert (tmp_path / path).exists(), path
    for kind in ("pi0", "openvla"):
        card = json.loads((tmp_path / "baselines" / kind / "medvla_e2e.json").read_text())
        assert card["training"]["steps_done"] == 2 and card["demos"]["episodes"] == 1
        for name, shielded in (("no-shield", False), ("shield", True)):
            trials = json.loads((tmp_path / f"baselines/trials-{kind}-{name}.json").read_text())
            assert trials["protocol"]["shielded"] is shielded
            assert trials["protocol"]["control"] == "low-level"
            assert trials["summary"]["trials"] == 1
        # the gate keeps a 2-step policy's commands from inserting unsafely
        assert result["figures"]["baselines"][kind]["shield"]["unsafe_goal"] == 0
    # reproduce.json: the wall time of every step, each baseline step too
    saved = json.loads((tmp_path / "reproduce.json").read_text())
    assert saved["complete"] is True and saved["failed"] is None
    assert saved["seconds"].keys() == {
        "prove", "scripted", "datagen", "vision-seed0-qwen25vl-1m-cot", "oracle-datagen",
        "oracle-qwen25vl-1m-cot", "oracle-internvl-1m-cot", "baselines-demos",
        "baselines-pi0-train", "baselines-pi0-no-shield", "baselines-pi0-shield",
        "baselines-openvla-train", "baselines-openvla-no-shield", "baselines-openvla-shield",
        "report", "total",
    }  # fmt: skip
    steps = {k: v for k, v in saved["seconds"].items() if k != "total"}
    assert all(v > 0 for v in steps.values())
    assert sum(steps.values()) <= saved["seconds"]["total"]
    assert saved["figures"]["baselines"]["demos"]["episodes"] == 1
    # a progress line per step
    assert [line.split(".")[0] for line in lines if line[:1].isdigit()] == [
        "1/7", "2/7", "3/7", "4/7", "5/7", "5/7", "5/7", "6/7", "7/7",
    ]  # fmt: skip
    assert _read(tmp_path / "models/oracle/internvl-1m-cot/medvla_model.json")["backbone"] == (
        "internvl"
    )
    oracle = saved["figures"]["oracle"]
    assert oracle["observation"] == "full" and list(oracle["models"]) == [
        "qwen25vl-1m-cot", "internvl-1m-cot",
    ]  # fmt: skip
    for name, entry in oracle["models"].items():
        assert entry["path"] == f"models/oracle/{name}"
        assert _read(tmp_path / entry["path"] / "medvla_model.json")["observation"] == "full"
        assert entry["offline"] == _read(tmp_path / entry["path"] / "eval-test.json")["metrics"]
    assert _read(tmp_path / "data-full" / "summary.json")["config"]["observation"] == "full"
    # the report's closed-loop table has the baselines' rows, unshielded before shielded
    models = report_content(tmp_path)["models"]
    trained = [
        (r["backbone"], r["observation"]) for r in models["offline"] if r["type"] == "trained here"
    ]
    assert trained == [  # one row per model, the paper's order, the views before the oracle
        ("qwen2.5-vl", "vision"), ("qwen2.5-vl", "full"), ("internvl", "full"),
    ]  # fmt: skip
    rows = [(r["paradigm"], r["shielded"]) for r in models["closed_loop"] if r["paradigm"]]
    assert rows == [
        ("OpenVLA-style", False), ("OpenVLA-style", True), ("π0-style", False), ("π0-style", True),
    ]  # fmt: skip
    html = (tmp_path / "report" / "report.html").read_text()
    assert html.count("OpenVLA-style <code>openvla</code>") == 2
    assert html.count("π0-style <code>pi0</code>") == 2


def test_reproduce_refuses_bad_settings_before_running_anything(tmp_path: Path) -> None:
    out = tmp_path / "run"
    for args, message in (
        (["--baseline-steps", "pi0=10,rt2=5"], "KIND=STEPS"),
        (["--baseline-steps", "pi0=0"], "STEPS"),
        (["--episodes", "0"], "--episodes"),
        (["--threads", "0"], "--threads"),
        (["--backbones", "qwen2.5-vl,rt2"], "backbones from"),
        (["--backbones", ""], "backbones from"),
        (["--size", "3m"], "--size"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--jobs", "0"], "--jobs must be at least 1"),
        (["--no-oracle", "--backbones", "internvl"], "the state oracle's backbones"),
    ):
        r = runner.invoke(app, ["reproduce", "--out", str(out), *args])
        assert r.exit_code == 2, (args, r.output)
        assert message in r.output, (args, r.output)
        assert not out.exists()  # refused before any step ran


def test_a_run_stopped_part_way_keeps_the_times_of_the_steps_it_ran(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import medvla_policy.reproduce as demo

    def broken(*args: object, **kwargs: object) -> Path:
        raise RuntimeError("datagen killed")

    monkeypatch.setattr(demo, "make_data", broken)
    with pytest.raises(RuntimeError, match="datagen killed"):
        demo.reproduce(tmp_path, trials=1, plant="fake", progress=False, say=lambda _: None)
    saved = json.loads((tmp_path / "reproduce.json").read_text())
    assert saved["complete"] is False and saved["failed"] == "datagen"
    assert saved["seconds"].keys() == {"prove", "scripted", "datagen", "total"}
    assert saved["figures"]["scripted"]["trials"] == 1


def test_a_run_stopped_at_a_later_seed_keeps_the_seeds_it_ran_and_the_recipe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import medvla_policy.reproduce as run
    import medvla_policy.reproduce.models as models
    import medvla_policy.reproduce.steps as steps

    trained: list[dict[str, Any]] = []
    looped: list[dict[str, Any]] = []

    def train(data: Path, out: Path, say: Any, progress: bool = False, **kw: Any) -> Path:
        trained.append(kw)
        return out

    def evaluate(model: Path, data: Path, gate: Any, out: Path) -> dict[str, Any]:
        per = {"A": {"support": 2, "accuracy": 0.25 * len(trained)}}
        return {"metrics": {"exact_match": 0.1 * len(trained), "macro_f1": 0.5, "per_function": per,
                            "gate_rejection_rate": 0.0, "unsafe_proposals": 0}}  # fmt: skip

    def loop(spec: Any, cert: Any, out: Path, **kw: Any) -> dict[str, Any]:
        looped.append(kw)
        if len(looped) == 4:
            raise RuntimeError("trials killed")
        return {"trials": 1, "success_rate": 1.0, "success_by_budget": {"3": 1.0},
                "rejections_by_reason": {}, "unsafe_goal": 0}  # fmt: skip

    monkeypatch.setattr(run, "make_data", lambda out, *a, **k: out)
    monkeypatch.setattr(models, "train_model", train)
    monkeypatch.setattr(steps, "evaluate_model", evaluate)  # what figures_of calls
    monkeypatch.setattr(steps, "closed_loop", loop)
    with pytest.raises(RuntimeError, match="trials killed"):
        run.reproduce(tmp_path, trials=1, seed=4, seeds=2, plant="fake", progress=False,
                      say=lambda _: None)  # fmt: skip
    saved = _read(tmp_path / "reproduce.json")
    assert saved["complete"] is False and saved["failed"] == "vision-seed5-qwen25vl-1m-cot"
    vision = saved["figures"]["vision"]
    assert vision["seeds"] == [4, 5] and "summary" not in vision  # not every seed ran
    assert list(vision["models"]) == [
        "seed4/qwen25vl-1m-cot", "seed4/qwen25vl-1m-nocot", "seed4/qwen25vl-1m-cot-nofs",
    ]  # fmt: skip
    assert [m["offline"]["exact_match"] for m in vision["models"].values()] == pytest.approx(
        [0.1, 0.2, 0.3]
    )
    # the best row's recipe, each seed its own reader, its other models on the seed's reader
    seed4 = str(tmp_path / "models" / "vision" / "seed4" / "qwen25vl-1m-cot")
    keys = ("seed", "cot", "roi_reader_from", "show_allowed")
    assert [tuple(kw[k] for k in keys) for kw in trained] == [
        (4, True, None, True), (4, False, seed4, True), (4, True, seed4, False),
        (5, True, None, True),
    ]  # fmt: skip
    for kw in trained:
        assert (kw["roi_reader"], kw["roi_reader_epochs"], kw["image_px"]) == (True, 15, 112)
        assert (kw["epochs"], kw["batch_size"], kw["lr"], kw["size"]) == (4.0, 8, 1e-3, "1m")
    assert {(kw["plant"], kw["seed"], kw["trials"]) for kw in looped} == {("sim-roi", 4, 1)}
