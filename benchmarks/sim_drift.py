"""The simulator's needle drift over an INSERT's execution window, and its INSERT duration.

The proof of ``insert-only-when-truly-aligned`` (``during_execution``) assumes that from the
moment the gate's state is measured until INSERT has finished, the true needle-hole error
moves by at most ``drift_per_s`` times the time elapsed, and that INSERT takes at most its
``duration_s`` (the spec's ``time:`` section). This measures both on the simulator.

For each of N random episodes (actuator noise on; ``medvla_sim.drift_eval``): good vision is set,
ALIGN_NEEDLE runs a few times, the state is observed (the instant the gate's state is measured,
physics time t0), then the stage holds for ``--hold`` seconds (the state ageing while a
proposer thinks; default: the spec's max age + clock skew) and INSERT executes. The true
lateral error is sampled after every physics call; the script prints the largest
|true(t) - true(t0)| per axis, the largest rate |true(t) - true(t0)| / (t - t0) over samples at
least 10 ms after t0, INSERT's physics duration, and whether the spec's ``time:`` values cover
them.

Usage:
    python benchmarks/sim_drift.py [--episodes 200] [--hold SECONDS] [--seed 0]
        [--spec specs/electrode_implantation.yaml]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="random episodes")
    ap.add_argument(
        "--hold",
        type=float,
        default=None,
        help="seconds the state ages, the stage holding (default: the spec's max age + skew)",
    )
    ap.add_argument("--seed", type=int, default=0, help="first episode seed")
    ap.add_argument("--spec", type=Path, default=ROOT / "specs" / "electrode_implantation.yaml")
    args = ap.parse_args()

    import medvla_sim as sim
    from medvla_safety.runtime.spec import load_spec
    from medvla_sim.drift_eval import measure_drift

    timing = load_spec(args.spec).timing
    hold = args.hold
    if hold is None:
        hold = 2.0 if timing is None else float(timing.max_state_age_s + timing.max_clock_skew_s)
    start = time.perf_counter()
    with sim.ImplantationPlant(sim.EpisodeConfig()) as plant:
        seeds = range(args.seed, args.seed + args.episodes)
        rep = measure_drift(plant, seeds, hold)
    wall = time.perf_counter() - start
    print(
        f"{rep.episodes} episodes ({rep.inserted} insertions through the hole), hold "
        f"{rep.hold_s} s then INSERT; {wall:.1f} s wall"
    )
    mx, my = rep.max_moved_um
    rx, ry = rep.max_rate_um_s
    print(f"largest |true(t) - true(t0)|: x {mx:.3g} um, y {my:.3g} um")
    print(f"largest drift rate (t - t0 >= 10 ms): x {rx:.3g} um/s, y {ry:.3g} um/s")
    print(f"INSERT physics duration: max {rep.insert_s[0]:.3f} s, min {rep.insert_s[1]:.3f} s")
    if timing is None:
        print("the spec has no time: section")
        return 1
    ok = True
    for measured, name in zip(rep.max_rate_um_s, ("true_err_x_um", "true_err_y_um"), strict=True):
        rate = timing.drift_per_s.get(name)
        holds = rate is not None and measured <= rate
        ok &= holds
        print(f"spec drift_per_s.{name} = {rate}: {'holds' if holds else 'DOES NOT HOLD'}")
    dur = timing.duration_s.get("INSERT")
    holds = dur is not None and rep.insert_s[0] <= dur
    ok &= holds
    print(f"spec duration_s.INSERT = {dur}: {'holds' if holds else 'DOES NOT HOLD'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
