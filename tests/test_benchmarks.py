"""Every script in ``benchmarks/`` runs at tiny settings and prints its figures, so none rots.

Each script runs in a fresh interpreter (warnings are errors) on this tree, with the smallest
settings that still go through all of its code; the test checks that it exits 0 and prints
the lines that carry its figures. The figures themselves depend on the machine and are not
asserted; what does not (verdicts, counts fixed by the settings, the spec's own checks) is.
Six scripts are run by the tests of the code they measure (``COVERED_ELSEWHERE``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
TINY_SPEC = "tests/specs/drug_injection.yaml"
N = r"[\d.,]+"  # a figure

# script -> (tiny arguments, patterns its output must match, slow: over ~2 s on an idle machine)
CASES: dict[str, tuple[list[str], list[str], bool]] = {
    "prove_speed": (
        ["--sizes", "3", "--repeat", "1"],
        [
            rf"electrode-implantation-v1: \[\('instant', 'PROVED'\), \('time', 'PROVED'\)\], "
            rf"\d+ checks, prove {N} s median of 1\b.* baseline without during_execution "
            rf"\(\d+ checks\) {N} s",
            rf"synthetic n=  3: 4 functions, 9 variables, \d+ checks, PROVED, prove {N} s",
        ],
        False,
    ),
    "certify_speed": (
        ["--sizes", "3"],
        [
            rf"electrode-implantation-v1 \(target <= 5 s\): (\d+)/\1 obligations re-checked by "
            rf"cvc5, 0 trusted, certify {N} s vs prove {N} s",
            r"synthetic n=3: (\d+)/\1 obligations re-checked by cvc5, 0 trusted",
        ],
        True,
    ),
    "gate_speed": (
        ["--n", "1000", "--checks", "200", "--fsync-checks", "20"],
        [
            rf"compiled guard +{N} us +ratio {N} \(target <= 3\)",
            rf"without audit +{N} us +\(target <= 5\)",
            rf"with audit, flushed +{N} us +\(target <= 30\)",
            rf"with audit, fsync +{N} us",
        ],
        False,
    ),
    "parse_worst_case": (
        ["--n", "1"],
        [
            r"'<' \+ spaces .*-> ",
            rf"worst case at the cap \(8192 chars\): {N} ms \(target <= 1 ms\)",
        ],
        False,
    ),
    "fuzz_speed": (
        ["--decisions", "4000", "--uniform-budget", "2000", "--seeds", "1"],
        [
            rf"one process: +{N} decisions/s \(1,000 in {N} s\)",
            rf"2 local processes: +{N} decisions/s in the workers"
            if (os.cpu_count() or 1) == 2
            else rf"\d+ local processes: +{N} decisions/s in the workers",
            rf"spec-guided states: \d+, solved by Z3 in {N} ms",
            rf"INSERT with exposure just past its bound +guided +{N} ms warm",
            rf"ALIGN_NEEDLE while the camera is down +guided +{N} ms warm",
            rf"ignores the E-stop latch +guided +{N} ms warm",
        ],
        True,
    ),
    "decision_delay": (
        ["--fake-trials", "2", "--sim-trials", "1", "--delay", "10"],
        [
            rf"fake plant, delay 0 s: success \d/2 .*rejections .*, mean decision latency {N} s",
            r"fake plant, delay 10 s: success \d/2 .*mean decision latency 10\.0 s \(simulated\)",
            r"MuJoCo plant, delay 10 s: success \d/1 .*mean decision latency 10\.0 s",
            r"fake: the same outcome with and without the delay in \d/2 trials",
            r"sim: the same outcome with and without the delay in \d/1 trials",
        ],
        True,
    ),
    "closed_loop": (
        ["--trials", "2", "--random-episodes", "2", "--plant", "fake"],
        [
            r"scripted expert, 2 trials x 6 rounds: success \d+%, unsafe insertions 0,",
            rf"per cycle: .*gate {N} ms.*; gate share {N}%",
            r"scripted expert, 2 trials x 3 rounds: success \d+%, unsafe insertions 0,",
            r"random proposer through the gate, 2 episodes: unsafe insertions 0, "
            r"unsafe executions 0 \(target 0\)",
        ],
        True,
    ),
    "sim_speed": (
        ["--trials", "2", "--rounds", "2", "--width", "64"],
        [
            r"2 trials x <= 2 rounds, 64x64 px",
            rf"render both views +: +{N} ms",
            rf"perception +: +{N} ms",
            rf"wall time of the whole run: {N} s",
        ],
        True,
    ),
    "sim_drift": (
        ["--episodes", "2"],
        [
            r"2 episodes \(2 insertions through the hole\)",
            rf"largest drift rate \(t - t0 >= 10 ms\): x {N}e-\d+ um/s",
            rf"INSERT physics duration: max {N} s",
            r"spec drift_per_s.true_err_x_um = 1/10: holds",
            r"spec duration_s.INSERT = 5/4: holds",
        ],
        True,
    ),
    "perception_error": (
        ["--scenes", "6"],
        [
            rf"perception error over 6 scenes \(256x256 px, {N} um/px",
            rf"x \(camera 1\): max {N} um +p99 {N} um",
            r"spec's perception_bound_um = 2.0: holds over these scenes",
        ],
        True,
    ),
    "assurance_speed": (
        ["--repeat", "1"],
        [
            r"case: \d+ nodes, top goal \w+",
            rf"traceability \(baseline\) +{N} ms",
            rf"build the case +{N} ms +\({N}x baseline\)",
            rf"SVG figures \(\d+\) +{N} ms",
        ],
        True,
    ),
    "report_speed": (
        ["--repeat", "1", "--no-pdf"],
        [
            rf"inputs made in {N} s",
            rf'"content \(read, hash, verify, summarise\)": "{N} s"',
            rf'"HTML \(content \+ plots \+ templates\)": "{N} s"',
        ],
        True,
    ),
    "mutants_breaking": (
        ["inject-only-when-safe", "--spec", TINY_SPEC, "--mutants", "3"],
        [
            r"original: all PROVED",
            r"inject-only-when-safe: broken by \d+ of \d+ mutants that load",
            rf"{N} s for \d+ mutants \({N} s each\); the original's proof",
        ],
        True,
    ),
    "mutation_speed": (
        ["--spec", TINY_SPEC, "--mutants", "3", "--rounds", "1", "--jobs", "1"],
        [
            r"round 1, +first killer, serial: old +[\d.]+ s wall .* 3 mutants, .* results "
            r"identical",
            r"round 1, +all killers, serial: .* 3 mutants, .* results identical",
            r"same results old and new \(verdicts; killing sets in the default mode\): True",
        ],
        True,
    ),
}

# scripts whose tiny run is a test of the code they measure
COVERED_ELSEWHERE = {
    "differential": "tests/prove/test_differential.py",  # the campaign at 20 specs
    "gpu_qwen25vl_3b": "tests/policy/test_policy_benchmarks.py",  # no-CUDA exit, CPU smoke
    "vlm_latency": "tests/policy/test_policy_benchmarks.py",
    "learned_latency": "tests/policy/train/test_speculative.py",
    "vision_baseline": "tests/policy/train/test_roi_reaches_the_model.py",  # on the ROI set
    "reader_verdicts": "tests/policy/test_policy_benchmarks.py",  # on a hand-made evaluation
}


def run_script(name: str, *args: str, timeout: int = 240) -> str:
    """Run ``benchmarks/NAME.py`` on this tree; its output (exit 0 asserted)."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    env.setdefault("MUJOCO_GL", "egl")
    out = subprocess.run(
        [sys.executable, "-W", "error", str(BENCH / f"{name}.py"), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert out.returncode == 0, f"{name} exited {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out.stdout


def assert_prints(name: str, stdout: str, patterns: list[str]) -> None:
    missing = [p for p in patterns if not re.search(p, stdout)]
    assert missing == [], f"{name} did not print {missing}\n{stdout}"


def test_every_benchmark_script_is_run_by_a_test() -> None:
    scripts = {p.stem for p in BENCH.glob("*.py")}
    assert scripts - set(CASES) - set(COVERED_ELSEWHERE) - set(HEAVY) == set()
    for name, test_file in COVERED_ELSEWHERE.items():
        assert f"{name}.py" in (ROOT / test_file).read_text("utf-8"), (name, test_file)


def _this_tree_as_a_commit() -> str | None:
    """A git ref of the working tree's tracked files (HEAD when clean); None outside git."""
    try:
        done = [
            subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
            for cmd in (["git", "stash", "create"], ["git", "rev-parse", "HEAD"])
        ]
    except OSError:
        return None
    refs = [d.stdout.strip() for d in done if d.returncode == 0 and d.stdout.strip()]
    return refs[0] if refs else None


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=[pytest.mark.slow] if CASES[n][2] else []) for n in CASES],
)
def test_the_benchmark_runs_at_tiny_settings_and_prints_its_figures(name: str) -> None:
    args, patterns, _ = CASES[name]
    if name == "mutation_speed":
        ref = _this_tree_as_a_commit()
        if ref is None:
            pytest.skip("mutation_speed compares with a git ref: not a git checkout")
        args = [*args, "--before", ref]  # the same code twice: the results must agree
    assert_prints(name, run_script(name, *args), patterns)


# ---- the scripts that need torch, a dataset or mutmut (slow) ---------------------------------
HEAVY = {
    "datagen_speed",
    "e2e_baselines",
    "mutation_kernel",
    "vision_ceiling",
    "vision_probe",
    "vision_roi_probe",
}


@pytest.mark.slow
def test_datagen_speed_at_tiny_settings() -> None:
    pytest.importorskip("faiss")
    out = run_script(
        *("datagen_speed", "--samples", "14", "--serial-samples", "7", "--dedup", "32"),
        *("--jobs", "2"),
    )
    assert_prints(
        "datagen_speed",
        out,
        [
            rf"serial jobs=1: 7 samples in {N} s",
            rf"local  jobs=2: 14 samples in {N} s",
            rf"speed-up of 2 processes over one: {N}x; 30,000 samples projected from 14: {N} min",
            rf"== dedup of 32 samples .*\n  \d+ distinct instructions; embed {N} s, search {N} s",
            rf"0\.999: +{N}% removed",
        ],
    )


@pytest.mark.slow
def test_e2e_baselines_at_tiny_settings(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    out = run_script(
        "e2e_baselines",
        *("--episodes", "1", "--minutes", "0.01", "--trials", "1", "--kinds", "pi0"),
        *("--out", str(tmp_path / "e2e")),
        timeout=280,
    )
    assert_prints(
        "e2e_baselines",
        out,
        [
            r"demos: \d+ steps, \{'success': 1\}",
            r'low-level scripted expert \{"unshielded": \{"successes": 1, "unsafe_insertions": 0',
            r'"shielded": \{"successes": 1, "unsafe_insertions": 0',
            rf'pi0 \{{"parameters": \d+, "train_seconds": {N}, "steps": \d+',
        ],
    )
    assert (tmp_path / "e2e" / "results.json").is_file()


@pytest.mark.slow
def test_mutation_kernel_at_tiny_settings(tmp_path: Path) -> None:
    pytest.importorskip("mutmut")
    out = run_script(
        "mutation_kernel",
        *(
            "--mutate",
            "medvla_safety/runtime/gate/proposal.py",
            "--tests",
            "tests/gate/test_proposal.py",
        ),
        *("--sample", "2", "--work", str(tmp_path / "work")),
        timeout=280,
    )
    assert_prints(
        "mutation_kernel",
        out,
        [
            r"mutated: medvla_safety/runtime/gate/proposal.py\ntests: tests/gate/test_proposal.py\n"
            r"mutants: \d+; sample: 2, seed 14",
            rf"after: .* score {N}% \(95% Wilson {N}%-{N}%\), wall {N} s",
        ],
    )
    # each sampled mutant was judged by the tests (mutmut gives up when none covers them)
    found = re.search(
        r"after: killed (\d+) \(\+(\d+) timeouts\), survived (\d+), no tests 0 of 2", out
    )
    assert found is not None and sum(map(int, found.groups())) == 2, out


@pytest.fixture(scope="module")
def vision_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny vision set in the datagen layout (``DIR/dataset``), labelled by the expert.

    Made here, not by ``datagen`` (which takes minutes even for 20 samples): the two scripts
    read only the rows' spec id, state, label and views.
    """
    import random

    datasets = pytest.importorskip("datasets")
    from PIL import Image

    from medvla_safety import load_spec

    spec = load_spec("electrode-implantation-v1")
    ceiling = _load("vision_ceiling")
    rng = random.Random(0)
    rows = []
    for i in range(10):
        state = {
            **spec.example_state(),
            "camera_ok": True,
            "range_initialized": True,
            "exposure": rng.choice([0.2, 0.5, 0.8]),
            "focus": rng.choice([0.3, 0.8]),
            "err_x_um": rng.uniform(-60, 60),
            "err_y_um": rng.uniform(-60, 60),
        }
        views = [Image.new("RGB", (56, 56), (40 * i % 256, 80, 120)) for _ in range(2)]
        rows.append(
            {
                "spec_id": spec.id,
                "state": json.dumps(state),
                "label": ceiling._label(spec, state),
                "images": views,
            }
        )
    out = tmp_path_factory.mktemp("vision")
    splits = {"train": rows[:7], "test": rows[7:]}
    datasets.DatasetDict(
        {k: datasets.Dataset.from_list(v) for k, v in splits.items()}
    ).save_to_disk(str(out / "dataset"))
    return out


def _load(name: str):  # type: ignore[no-untyped-def]
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_vision_ceiling_at_tiny_settings(vision_set: Path) -> None:
    out = run_script("vision_ceiling", "--data", str(vision_set), "--draws", "2")
    assert_prints(
        "vision_ceiling",
        out,
        [
            r"3 test rows; 112 px views: 8\.9 um per pixel",
            r"exact reader +100\.0%",  # the labels are the expert's on the exact state
            rf"offset \+-1\.0 px \(8\.9 um\), exposure, focus +{N}%",
            rf"offset sigma 1\.0 px \(8\.9 um\), exposure 0\.01, focus 0\.02: {N}%",
        ],
    )


@pytest.mark.slow
def test_vision_probe_at_tiny_settings(vision_set: Path) -> None:
    pytest.importorskip("torch")
    out = run_script(
        "vision_probe",
        *("--data", str(vision_set), "--image-px", "56", "--epochs", "1", "--batch-size", "4"),
        timeout=280,
    )
    figures = json.loads(out.strip().splitlines()[-1])
    assert (figures["train_rows"], figures["steps"], figures["image_px"]) == (7, 2, 56)
    assert 0.0 <= figures["decision_accuracy"] <= 1.0
    from medvla_safety import load_spec

    assert set(figures["by_label"]) <= set(load_spec("electrode-implantation-v1").function_names)


@pytest.mark.slow
def test_vision_roi_probe_at_tiny_settings() -> None:
    pytest.importorskip("torch")
    out = run_script("vision_roi_probe", "--states", "20", "--epochs", "1", timeout=280)
    assert_prints(
        "vision_roi_probe",
        out,
        [
            r"20 states \(16 train, 4 held out\), true error uniform in \+-40 um per axis",
            rf"cost per cycle: ROI pair \(512 px readout \+ crop\) {N} ms",
            rf"ROI 1\.95 um/px \(144x176 px, 1\.95 um/px\) centroid: r -?{N}, spread {N}%",
            rf"ROI 1\.95 um/px .* cnn: r -?{N}, spread {N}%, MAE {N} um "
            rf"\({N} um where \|error\| <= 10 um\); 1 steps",
            rf"112 px view \(32x39 px, 8\.93 um/px\) centroid: r -?{N}",
            rf"112 px view .* cnn: r -?{N}",
        ],
    )
    figures = json.loads(out.strip().splitlines()[-1])
    assert (figures["states"], figures["train"], figures["test"]) == (20, 16, 4)
    # the centroid on the ROI reads the offset even from 16 training states
    assert figures["roi_centroid"]["mae_um"] < 1.5
