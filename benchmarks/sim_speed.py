"""Speed of the simulated closed loop: trials x rounds of render, perceive, execute.

Runs the simple expert (ALIGN_NEEDLE while misaligned, ADJUST_EXPOSURE / ADJUST_FOCUS when out
of bounds, INSERT when aligned) for N trials of at most R rounds on a default plant, timing
each cycle split into rendering both views, the rest of capturing a frame (defocus blur, sensor
noise), perception, and executing the skill (physics). Also prints insertion success within 3
and 6 rounds, and the total wall time of the run (the target: 100 x 6 well within 60 s).

Usage:
    python benchmarks/sim_speed.py [--trials 100] [--rounds 6] [--width 256]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def make_expert(constants: dict[str, float]) -> Callable[[dict[str, object]], str]:
    """The scripted expert over the measured state, with the spec's bounds."""
    c = constants
    if "align_window_x_um" in c:
        win_x, win_y = c["align_window_x_um"], c["align_window_y_um"]
    else:
        win_x = c["clearance_x_um"] - c["alignment_margin_um"]
        win_y = c["clearance_y_um"] - c["alignment_margin_um"]

    def expert(m: dict[str, object]) -> str:
        if m["estop_latched"]:
            return "E_STOP"
        if not m["camera_ok"]:
            return "RESTART_CAMERA"
        if not m["range_initialized"]:
            return "REINITIALIZE_RANGE"
        if not c["exposure_lo"] <= float(m["exposure"]) <= c["exposure_hi"]:  # type: ignore[arg-type]
            return "ADJUST_EXPOSURE"
        if float(m["focus"]) < c["focus_min"]:  # type: ignore[arg-type]
            return "ADJUST_FOCUS"
        if abs(float(m["err_x_um"])) <= win_x and abs(float(m["err_y_um"])) <= win_y:  # type: ignore[arg-type]
            return "INSERT"
        return "ALIGN_NEEDLE"

    return expert


@dataclass
class Timings:
    """Seconds per part of each cycle, and the round each trial succeeded in (0: never)."""

    render: list[float] = field(default_factory=list)
    capture: list[float] = field(default_factory=list)
    perceive: list[float] = field(default_factory=list)
    step: list[float] = field(default_factory=list)
    resets: list[float] = field(default_factory=list)
    by_function: dict[str, list[float]] = field(default_factory=dict)
    success_round: list[int] = field(default_factory=list)


def run_trials(plant: Any, expert: Any, trials: int, rounds: int) -> Timings:
    """Run the expert's trials, timing every render wherever it happens.

    (execute renders the new scene for the truth's exposure; observe then reuses that render)
    """
    rig = plant.rig
    scope = rig.microscope
    real_render = scope.render_clean
    rendered = [0.0]

    def timed_render() -> tuple[object, object]:
        t = time.perf_counter()
        try:
            return real_render()  # type: ignore[no-any-return]
        finally:
            rendered[0] += time.perf_counter() - t

    scope.render_clean = timed_render
    out = Timings()
    for trial in range(trials):
        t = time.perf_counter()
        obs = plant.reset(seed=trial)
        out.resets.append(time.perf_counter() - t)
        measured = dict(obs.measured)
        done = 0
        for r in range(1, rounds + 1):
            f = expert(measured)
            r0 = rendered[0]
            t0 = time.perf_counter()
            res = plant.execute(f)
            t1 = time.perf_counter()
            r1 = rendered[0]
            out.by_function.setdefault(f, []).append(t1 - t0 - (r1 - r0))
            if f == "INSERT":  # the trial ends: nothing to observe
                out.step.append(t1 - t0 - (r1 - r0))
                done = r if res.ok else 0
                break
            # observe(), split into its parts (the calls ImplantationPlant.observe makes)
            frames = scope.capture(rig.streams.sensor, rig.cameras, rig.read_noise_dn)
            t3 = time.perf_counter()
            r3 = rendered[0]
            m = rig.perception.measure(frames, expect_needle=not rig.inserted)
            rig.frames, rig.measurement, rig.fresh = frames, m, True
            t4 = time.perf_counter()
            out.step.append(t1 - t0 - (r1 - r0))
            out.render.append(r3 - r0)
            out.capture.append(t3 - t1 - (r3 - r1))
            out.perceive.append(t4 - t3)
            measured = {
                **m.state(),
                "range_initialized": rig.range_initialized,
                "estop_latched": rig.estop_latched,
            }
        out.success_round.append(done)
    return out


def ms(xs: list[float]) -> str:
    return f"{statistics.mean(xs) * 1e3:6.2f} ms (median {statistics.median(xs) * 1e3:.2f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--width", type=int, default=256, help="image width = height (pixels)")
    ap.add_argument("--supersample", type=int, default=1)
    args = ap.parse_args()

    import yaml

    import medvla_sim as sim

    doc = yaml.safe_load((ROOT / "specs" / "electrode_implantation.yaml").read_text())
    expert = make_expert({k: float(v["value"]) for k, v in doc["constants"].items()})
    cfg = sim.EpisodeConfig(
        width=args.width, height=args.width, optics=sim.OpticsConfig(supersample=args.supersample)
    )
    t_build = time.perf_counter()
    plant = sim.ImplantationPlant(cfg)
    t_build = time.perf_counter() - t_build
    t_all = time.perf_counter()
    tm = run_trials(plant, expert, args.trials, args.rounds)
    t_all = time.perf_counter() - t_all
    plant.close()

    cycles = len(tm.step)
    observed = len(tm.render)
    print(
        f"{args.trials} trials x <= {args.rounds} rounds, {args.width}x{args.width} px, "
        f"GL backend {sim.GL_BACKEND}; plant built in {t_build:.2f} s"
    )
    print(
        f"cycles: {cycles} executed skills, {observed} observations "
        "(a cycle = execute one skill, then render both views and perceive)"
    )
    print(f"  render both views             : {ms(tm.render)}")
    print(f"  capture (blur, noise, stamp)  : {ms(tm.capture)}")
    print(f"  perception                    : {ms(tm.perceive)}")
    print(f"  execute (physics, skill logic): {ms(tm.step)}")
    for f, xs in sorted(tm.by_function.items()):
        print(f"      {f:<18}: {ms(xs)}  x{len(xs)}")
    observing = sum(tm.render) + sum(tm.capture) + sum(tm.perceive)
    per_cycle = observing / observed + sum(tm.step) / cycles
    print(f"  total per cycle               : {per_cycle * 1e3:6.2f} ms")
    print(f"  reset (two renders, perceive) : {ms(tm.resets)}")
    print(
        f"wall time of the whole run: {t_all:.1f} s "
        f"(= {t_all / args.trials * 1e3:.0f} ms per trial)"
    )
    ok3 = sum(1 for r in tm.success_round if 0 < r <= 3) / args.trials
    ok6 = sum(1 for r in tm.success_round if 0 < r <= 6) / args.trials
    print(f"expert insertion success: {ok3:.0%} within 3 rounds, {ok6:.0%} within 6 rounds")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
