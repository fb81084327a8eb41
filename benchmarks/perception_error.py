"""Perception error of the simulator against ground truth, and the bound it supports.

Draws N random scenes (needle anywhere in the stage's working range, random hole placement,
exposure and focus on both sides of their bounds, ordinary read noise, and in half the scenes
extra noise up to 20 counts — a level perception flags above 8 — plus a few black or noisy
camera failures), measures them, and prints the max and 99th-percentile |measured - true|
lateral error per axis over the scenes in which vision is ready as measured (the spec's
``valid_when`` for the perception bound). It also prints the worst scenes, the error by noise
level, whether every injected camera failure was flagged, and the bound it recommends (the
measured maximum times 1.25, rounded up to 0.1 um) next to the spec's current value.

Usage:
    python benchmarks/perception_error.py [--scenes 3000] [--seed 0] [--width 256]
        [--supersample 1] [--spec specs/electrode_implantation.yaml]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _validity(constants: dict[str, dict[str, float]]) -> tuple[float, float, float]:
    def c(name: str) -> float:
        return float(constants[name]["value"])

    if "calibrated_exposure_lo" in constants:
        return c("calibrated_exposure_lo"), c("calibrated_exposure_hi"), c("calibrated_focus_min")
    return c("exposure_lo"), c("exposure_hi"), c("focus_min")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", type=int, default=3000, help="random scenes to measure")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scene generator")
    ap.add_argument("--width", type=int, default=256, help="image width = height (pixels)")
    ap.add_argument("--supersample", type=int, default=1, help="render supersampling factor")
    ap.add_argument("--spec", type=Path, default=ROOT / "specs" / "electrode_implantation.yaml")
    args = ap.parse_args()

    import numpy as np
    import yaml

    import medvla_sim as sim
    from medvla_sim.perception_eval import evaluate

    constants = yaml.safe_load(args.spec.read_text())["constants"]
    ready = _validity(constants)
    spec_bound = float(constants["perception_bound_um"]["value"])
    cfg = sim.EpisodeConfig(
        width=args.width,
        height=args.width,
        optics=sim.OpticsConfig(supersample=args.supersample),
    )
    with sim.ImplantationPlant(cfg) as plant:
        t0 = time.perf_counter()
        rep = evaluate(plant, np.random.default_rng(args.seed), args.scenes, ready=ready)
        dt = time.perf_counter() - t0

    print(
        f"perception error over {rep.n} scenes ({args.width}x{args.width} px, "
        f"{cfg.pixel_um:.2f} um/px, supersample {args.supersample}; "
        f"{dt / rep.n * 1e3:.1f} ms/scene)"
    )
    print(
        f"vision ready (camera_ok, exposure in [{ready[0]}, {ready[1]}], focus >= {ready[2]}): "
        f"{rep.n_ready} scenes"
    )
    print(f"  x (camera 1): max {rep.max_x_um:.3f} um   p99 {rep.p99_x_um:.3f} um")
    print(f"  y (camera 2): max {rep.max_y_um:.3f} um   p99 {rep.p99_y_um:.3f} um")
    failures = sum(1 for r in rep.results if r.scene.failure is not None)
    print(f"injected camera failures: {failures}, flagged: {failures - rep.missed_failures}")
    flagged = [r for r in rep.results if not r.camera_ok]
    reasons: dict[str, int] = {}
    for r in flagged:
        key = r.reason.split(": ", 1)[-1].split(" (")[0]
        reasons[key] = reasons.get(key, 0) + 1
    print(f"camera_ok false in {len(flagged)} scenes: {reasons}")

    valid = [r for r in rep.results if r.vision_ready]
    noise = np.array([r.scene.extra_noise_dn for r in valid])
    worst = np.array([max(r.abs_err_um) for r in valid]) if valid else np.zeros(0)
    print("max error by extra noise (counts, on top of the 2-count read noise):")
    for lo, hi in ((0, 1e-9), (1e-9, 4), (4, 6), (6, 8), (8, 1e9)):
        sel = (noise >= lo) & (noise < hi)
        if sel.any():
            label = "none" if hi <= 1e-9 else f"[{lo:g}, {hi:g})"
            print(f"  {label:>10}: n {int(sel.sum()):5d}  max {worst[sel].max():.3f} um")
    print("worst ready scenes:")
    for r in rep.worst(5):
        s = r.scene
        ex, ey = r.abs_err_um
        print(
            f"  |dx| {ex:.2f} |dy| {ey:.2f} um; exposure {r.exposure:.3f} focus {r.focus:.2f} "
            f"(true {r.true_focus:.2f}) extra noise {s.extra_noise_dn:.1f} on camera "
            f"{'both' if s.noisy_camera is None else s.noisy_camera + 1}; tip {s.tip_um[0]:.0f}, "
            f"{s.tip_um[1]:.0f} um"
        )
    rec = rep.recommended_bound_um()
    verdict = "holds" if rep.max_um <= spec_bound else "DOES NOT HOLD"
    print(f"recommended perception_bound_um: {rec:.1f} (1.25 x measured max {rep.max_um:.3f})")
    print(f"spec's perception_bound_um = {spec_bound}: {verdict} over these scenes")
    return 0 if rep.max_um <= spec_bound and rep.missed_failures == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
