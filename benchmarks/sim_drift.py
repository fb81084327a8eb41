"""The simulator's needle drift over an INSERT's execution window, and its INSERT duration.

The proof of ``insert-only-when-truly-aligned`` (``during_execution``) assumes that from the
moment the gate's state is measured until INSERT has finished, the true needle-hole error
moves by at most ``drift_per_s`` times the time elapsed, and that INSERT takes at most its
``duration_s`` (the spec's ``time:`` section). This measures both on the simulator.

For each of N random episodes (actuator noise on): good vision is set, ALIGN_NEEDLE runs a few
times, the state is observed (the instant the gate's state is measured, physics time t0),
then the stage holds for ``--hold`` seconds (the state ageing while a proposer thinks) and
INSERT executes. The true lateral error is sampled after every physics call; the script
prints the largest |true(t) - true(t0)| per axis, the largest rate |true(t) - true(t0)| /
(t - t0) over samples at least 10 ms after t0, INSERT's physics duration, and whether the
spec's ``time:`` values cover them.

Usage:
    python benchmarks/sim_drift.py [--episodes 200] [--hold 2.0] [--seed 0]
        [--spec specs/electrode_implantation.yaml]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="random episodes")
    ap.add_argument("--hold", type=float, default=2.0, help="seconds the state ages (stage holds)")
    ap.add_argument("--seed", type=int, default=0, help="first episode seed")
    ap.add_argument("--spec", type=Path, default=ROOT / "specs" / "electrode_implantation.yaml")
    args = ap.parse_args()

    import mujoco
    import numpy as np

    import sim
    from medvla_safety.spec import load_spec

    spec = load_spec(args.spec)
    timing = spec.timing
    samples: list[tuple[float, float, float]] = []  # (physics time, true err x, true err y)
    rig_ref: list[Any] = []
    real_step = mujoco.mj_step

    def sampling_step(m: Any, d: Any, nstep: int = 1) -> None:
        real_step(m, d, nstep=nstep)
        if rig_ref:
            ex, ey = rig_ref[0].true_errors_um()
            samples.append((float(d.time), ex, ey))

    mujoco.mj_step = sampling_step  # type: ignore[assignment]
    worst = np.zeros(2)
    worst_rate = np.zeros(2)
    durations: list[float] = []
    inserted = 0
    start = time.perf_counter()
    with sim.ImplantationPlant(sim.EpisodeConfig()) as plant:
        for i in range(args.episodes):
            plant.reset(seed=args.seed + i)
            plant.set_state(
                {"exposure": 0.5, "focus": 0.95, "camera_ok": True, "range_initialized": True}
            )
            for _ in range(3):
                plant.execute("ALIGN_NEEDLE")
            plant.observe()
            rig = plant.rig
            rig_ref[:] = [rig]
            data = rig.scene.data
            t0 = float(data.time)
            e0 = np.array(rig.true_errors_um())
            samples.clear()
            rig.scene.move_to(rig.scene.target_um(), settle_s=args.hold, stop_on_contact=False)
            t_insert = float(data.time)
            result = plant.execute("INSERT")
            durations.append(float(data.time) - t_insert)
            inserted += bool(result.ok)
            rig_ref.clear()
            for t, ex, ey in samples:
                moved = np.abs(np.array([ex, ey]) - e0)
                worst = np.maximum(worst, moved)
                if t - t0 >= 0.01:
                    worst_rate = np.maximum(worst_rate, moved / (t - t0))
    mujoco.mj_step = real_step  # type: ignore[assignment]
    wall = time.perf_counter() - start

    print(
        f"{args.episodes} episodes ({inserted} insertions through the hole), hold {args.hold} s "
        f"then INSERT; {wall:.1f} s wall"
    )
    print(f"largest |true(t) - true(t0)|: x {worst[0]:.3g} um, y {worst[1]:.3g} um")
    print(
        f"largest drift rate (t - t0 >= 10 ms): x {worst_rate[0]:.3g} um/s, "
        f"y {worst_rate[1]:.3g} um/s"
    )
    print(f"INSERT physics duration: max {max(durations):.3f} s, min {min(durations):.3f} s")
    if timing is None:
        print("the spec has no time: section")
        return 1
    ok = True
    for axis, name in enumerate(("true_err_x_um", "true_err_y_um")):
        rate = timing.drift_per_s.get(name)
        holds = rate is not None and worst_rate[axis] <= rate
        ok &= holds
        print(f"spec drift_per_s.{name} = {rate}: {'holds' if holds else 'DOES NOT HOLD'}")
    dur = timing.duration_s.get("INSERT")
    holds = dur is not None and max(durations) <= dur
    ok &= holds
    print(f"spec duration_s.INSERT = {dur}: {'holds' if holds else 'DOES NOT HOLD'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
