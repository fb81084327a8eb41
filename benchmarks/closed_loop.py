"""The closed loop in the MuJoCo simulator: the paper's protocol through the verified gate.

Run: MUJOCO_GL=egl python benchmarks/closed_loop.py [--trials 100] [--random-episodes 1000]

Prints, for the scripted expert with perception noise: success at 3 and 6 rounds (the paper:
73% and 95%), unsafe insertions, wall time of 100 trials x 6 rounds (target <= 60 s), time
per cycle by stage and the gate's share (target < 1%); then a random proposer through the
gate over many episodes (target: zero unsafe insertions).
"""

from __future__ import annotations

import argparse
import logging
import time

from medvla_safety.analysis.plugins import create_proposer, plant_factory
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import default_gate, run_trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--random-episodes", type=int, default=1000)
    ap.add_argument("--plant", default="sim")
    args = ap.parse_args()
    logging.getLogger("medvla_safety.gate").setLevel(logging.ERROR)
    spec = load_spec("electrode-implantation-v1")
    cert = Certificate.from_report(prove(spec))
    factory = plant_factory(args.plant, {})
    for budget in (6, 3):
        t0 = time.perf_counter()
        r = run_trials(
            spec,
            make_plant=lambda: factory(()),
            make_proposer=lambda: create_proposer("scripted"),
            make_gate=default_gate(spec, cert),
            trials=args.trials,
            max_rounds=budget,
            seed=0,
        )
        wall = time.perf_counter() - t0
        s = r.summary()
        ms = s["time_per_cycle_ms"]
        print(
            f"scripted expert, {args.trials} trials x {budget} rounds: success "
            f"{s['success_rate']:.0%}, unsafe insertions {s['unsafe_goal']}, "
            f"E_STOPs {s['halted']}, handovers {s['handovers']}, wall {wall:.1f} s "
            f"(incl. plant start-up; target <= 60 s at 6 rounds)"
        )
        if budget == 6:
            print(
                "  success within k rounds: "
                + ", ".join(f"{k}: {v:.0%}" for k, v in s["success_by_budget"].items())
            )
            print(
                "  per cycle: "
                + ", ".join(f"{k} {v:.2f} ms" for k, v in ms.items())
                + f"; gate share {s['gate_share']:.2%} (target < 1%)"
            )
    t0 = time.perf_counter()
    r = run_trials(
        spec,
        make_plant=lambda: factory(()),
        make_proposer=lambda: create_proposer("random", seed=1),
        make_gate=default_gate(spec, cert),
        trials=args.random_episodes,
        max_rounds=6,
        seed=10_000,
    )
    s = r.summary()
    print(
        f"random proposer through the gate, {args.random_episodes} episodes: unsafe "
        f"insertions {s['unsafe_goal']}, unsafe executions {s['unsafe_executions']} "
        f"(target 0), outcomes: success {s['successes']}, handover {s['handovers']}, "
        f"E_STOP {s['halted']}, budget {s['budget_exhausted']}; "
        f"{time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
