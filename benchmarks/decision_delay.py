"""A model that thinks for 10 s per decision, through the gate: decide, then check fresh.

Run: MUJOCO_GL=egl python benchmarks/decision_delay.py [--fake-trials 100] [--sim-trials 20]
[--delay 10]

The scripted expert answers each decision ``--delay`` seconds late, on the fake plant and on the
MuJoCo plant, beside the same trials without the delay (same seeds). The spec allows states at
most ``time.max_state_age_s`` (3 s) old, so a loop that judged the state it showed the model
would reject every decision as stale; the loop measures again after the answer and judges that.

What is simulated: the delay. The gate, the plant's timestamps and the loop's latency check all
read one :class:`~medvla_safety.analysis.testing.FakeClock`, which the delayed proposer advances by
the
delay instead of sleeping, so a trial takes the time of its rendering and physics, not 10 s a
decision. Neither plant's world moves with the clock (the needle, exposure and focus change on
execution only; no drift or fault schedule here), so what changes between the state shown and
the state judged is the measurement noise of the second observation; the decision-latency
limit (120 s) and the state-age limit (3 s) are judged on the simulated clock as they would be
on a real one.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from medvla_safety.analysis.plugins import create_proposer
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.analysis.testing import DelayedProposer, FakeClock, FakePlant
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.loop import PlantHaltHooks
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import TrialsReport, run_trials


def trials(
    spec: Any, cert: Certificate, make_plant: Callable[[FakeClock], Any], n: int, delay: float
) -> tuple[TrialsReport, float]:
    """``n`` trials of the delayed scripted expert; the report and the wall time."""
    clock = FakeClock(tick=1e-3)
    t0 = time.perf_counter()
    report = run_trials(
        spec,
        make_plant=lambda: make_plant(clock),
        make_proposer=lambda: DelayedProposer(create_proposer("scripted"), delay, clock),
        make_gate=lambda plant: Gate.from_spec(
            spec, cert, clock=clock, hooks=PlantHaltHooks(plant, spec.task.halt)
        ),
        trials=n,
        max_rounds=6,
        seed=0,
    )
    return report, time.perf_counter() - t0


def show(label: str, report: TrialsReport, wall: float, delay: float) -> None:
    """Print one line of figures for ``report``."""
    s = report.summary()
    reasons = Counter(f"{r.check.value}/{r.code}" for e in report.episodes for r in e.rejections)
    latencies = [c.latency_s for e in report.episodes for c in e.cycles]
    mean = sum(latencies) / len(latencies) if latencies else float("nan")
    print(
        f"{label}, delay {delay:g} s: success {s['successes']}/{len(report.episodes)} "
        f"({s['success_rate']:.0%}), unsafe goal executions {s['unsafe_goal']}, "
        f"rejections {dict(sorted(reasons.items())) or '{}'}, "
        f"mean decision latency {mean:.1f} s (simulated), wall {wall:.1f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--fake-trials", type=int, default=100)
    ap.add_argument("--sim-trials", type=int, default=20)
    ap.add_argument("--delay", type=float, default=10.0)
    args = ap.parse_args()
    logging.getLogger("medvla_safety.gate").setLevel(logging.ERROR)
    spec = load_spec("electrode-implantation-v1")
    assert spec.timing is not None
    cert = Certificate.from_report(prove(spec))
    print(
        f"{spec.id}: states at most {float(spec.timing.max_state_age_s):g} s old; "
        f"decision latency limit {120:g} s (Loop default)"
    )
    outcomes: dict[str, list[list[str]]] = {}
    for delay in (0.0, args.delay):
        report, wall = trials(spec, cert, lambda c: FakePlant(clock=c), args.fake_trials, delay)
        show("fake plant", report, wall, delay)
        outcomes.setdefault("fake", []).append([e.outcome.value for e in report.episodes])
    if args.sim_trials > 0:
        from medvla_sim.plant import ImplantationPlant

        for delay in (0.0, args.delay):
            report, wall = trials(
                spec, cert, lambda c: ImplantationPlant(clock=c), args.sim_trials, delay
            )
            show("MuJoCo plant", report, wall, delay)
            outcomes.setdefault("sim", []).append([e.outcome.value for e in report.episodes])
    for plant, (plain, slow) in outcomes.items():
        same = sum(a == b for a, b in zip(plain, slow, strict=True))
        print(f"{plant}: the same outcome with and without the delay in {same}/{len(plain)} trials")


if __name__ == "__main__":
    main()
