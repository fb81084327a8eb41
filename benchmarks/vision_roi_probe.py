"""Does the region of interest (``medvla_policy.roi``) carry the needle's offset? (issue 25 §2)

Renders ``--states`` scenes of the plant (hole placed ±25 µm from nominal, needle at a true error
uniform in ``±--err-range-um`` per axis, brightness within the exposure bounds, defocus within ±50
µm, sensor noise), each twice: the 128 px frames the plant delivers today, resized to the 112 px
views the model is shown, and the ROI readout at 512 px (1.95 µm per pixel) cut by
:func:`medvla_policy.roi.build_roi`. Then, from the pixels only, on a held-out share of the
states:

* **centroid**: an intensity centroid of the needle (dark) in the tip window minus that of the
  hole (bright) in the hole window, mapped to µm by two calibration constants per axis (a gain
  and an offset, least squares on the training states);
* **cnn**: a small CNN (two convolutions, two spatial soft-argmax keypoints, a linear head;
  torch on one thread) that regresses the error from the window's pixels; camera 2's images
  are mirrored so one network reads both axes.

Both run on the same windows (in µm) of the 112 px views, for comparison. Printed per method:
Pearson r with the true error, spread (std of predictions / std of truth) and MAE (µm),
pooled over both axes (and the MAE where the true error is within ±10 µm), against the
issue's targets (r ≥ 0.95, spread ≥ 80%, MAE ≤ 1.5 µm); the cost of an ROI pair (readout +
crop) per cycle; and a JSON line with every figure. ``--cache`` keeps the renders (~5 min for
2,000 states on one core) for reruns.

    python benchmarks/vision_roi_probe.py --states 2000 --epochs 20 --cache out/roi/s2000.npz
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[Any]
VIEW_PX = 112  # what the model is shown today (the processor's max_pixels = 112 × 112)
PLANT_PX = 128


def render(n: int, err_range: float, seed: int) -> dict[str, Any]:
    """Render ``n`` states: luminance windows of the ROI and of the 112 px views, truths, costs."""
    from PIL import Image

    from medvla_policy.roi import RoiLayout, build_roi
    from medvla_sim.config import OpticsConfig
    from medvla_sim.microscope import CameraState, Microscope
    from medvla_sim.roi_view import RoiReadout
    from medvla_sim.scene import Geometry, Scene

    g, optics, layout = Geometry(), OpticsConfig(), RoiLayout()
    scene = Scene(g, PLANT_PX, PLANT_PX)
    scope = Microscope(scene, PLANT_PX, PLANT_PX, optics)
    readout = RoiReadout(scope, 512)
    window = layout.readout_window(512, 512)
    (v_tip, v_cols), (v_hole, _) = layout.windows(VIEW_PX, VIEW_PX)
    rng = np.random.default_rng(seed)
    noise_rng = np.random.default_rng(seed + 1)
    cams = (CameraState(), CameraState())
    scope.set_led(0.5)
    gain = scope.true_exposure() / 0.5
    roi_imgs, view_imgs, truth = [], [], []
    t_view = t_roi = 0.0
    for _ in range(n):
        hole = rng.uniform(-25.0, 25.0, size=2)
        err = rng.uniform(-err_range, err_range, size=2)
        scene.set_hole_offset(float(hole[0]), float(hole[1]))
        tip = hole + err
        scene.teleport((float(tip[0]), float(tip[1]), g.hover_height_um))
        scope.set_led(float(rng.uniform(0.38, 0.62)) / gain)
        scope.set_defocus(float(rng.uniform(-50.0, 50.0)))
        scope.invalidate()
        t0 = time.perf_counter()
        frames = scope.capture(noise_rng, cams, optics.read_noise_dn)
        t1 = time.perf_counter()
        roi = build_roi(readout.capture(noise_rng, cams, optics.read_noise_dn, window))
        t2 = time.perf_counter()
        t_view, t_roi = t_view + t1 - t0, t_roi + t2 - t1
        assert roi.ok, roi.status
        roi_imgs.append(np.stack([_lum(im) for im in roi.images]))
        pair = []
        for f in frames:
            small = np.asarray(
                Image.fromarray(f).resize((VIEW_PX, VIEW_PX), Image.Resampling.BICUBIC)
            )
            y = _lum(small)
            pair.append(np.concatenate([y[v_tip, v_cols], y[v_hole, v_cols]], axis=0))
        view_imgs.append(np.stack(pair))
        true = scene.tip_um() - scene.hole_um()
        truth.append((float(true[0]), float(true[1])))
    readout.close()
    scope.close()
    return {
        "roi": np.stack(roi_imgs),
        "view": np.stack(view_imgs),
        "truth": np.asarray(truth),
        "tip_rows": (roi.tip_rows, v_tip.stop - v_tip.start),
        "pixel_um": (roi.pixel_um, g.pixel_um(VIEW_PX)),
        "ms_view": 1e3 * t_view / n,
        "ms_roi": 1e3 * t_roi / n,
    }


def load_or_render(cache: str | None, n: int, err_range: float, seed: int) -> dict[str, Any]:
    """The rendered states, from ``cache`` when it holds this very setting."""
    import os

    key = f"{n}-{err_range}-{seed}"
    if cache and os.path.isfile(cache):
        with np.load(cache) as z:
            if str(z["key"]) == key:
                return {
                    **{k: z[k] for k in ("roi", "view", "truth")},
                    "tip_rows": tuple(int(v) for v in z["tip_rows"]),
                    "pixel_um": tuple(float(v) for v in z["pixel_um"]),
                    "ms_view": float(z["ms_view"]),
                    "ms_roi": float(z["ms_roi"]),
                }
    data = render(n, err_range, seed)
    if cache:
        os.makedirs(os.path.dirname(cache) or ".", exist_ok=True)
        arrays = {"key": np.asarray(key), **{k: np.asarray(v) for k, v in data.items()}}
        np.savez(cache, **arrays)  # type: ignore[arg-type]
    return data


def _lum(frame: Array) -> Array:
    out: Array = frame.astype(np.float32).mean(axis=-1) / 255.0
    return out


def _sym_centroid(mass: Array, start: float, half: float) -> float:
    u = np.arange(mass.shape[0], dtype=np.float64)
    c = start
    for _ in range(8):
        cover = np.clip(half + 0.5 - np.abs(u - c), 0.0, 1.0)
        m = mass * cover
        if m.sum() <= 0:
            return c
        c = float((m * u).sum() / m.sum())
    return c


def centroid_raw(img: Array, tip_rows: int, pixel_um: float) -> float:
    """Needle column minus hole column (pixels) in one stacked window image."""
    tip, hole = img[:tip_rows], img[tip_rows:]
    width = img.shape[1]
    centre = (width - 1) / 2
    dark = np.maximum(np.median(tip) - tip - 0.03, 0.0).sum(axis=0)
    needle = _sym_centroid(dark, float(np.argmax(dark)), 25.0 / pixel_um + 1.0)
    half = math.floor(55.0 / pixel_um)  # the hole (±50 um), not the pad edge (±65 um)
    lo, hi = max(0, math.floor(centre) - half), min(width, math.ceil(centre) + half + 1)
    core = hole[:, lo:hi]
    bright = np.maximum(core - np.median(core, axis=1, keepdims=True) - 0.01, 0.0).sum(axis=0)
    # the window holds camera 2's 50 um hole
    hole_c = lo + _sym_centroid(bright, float(np.argmax(bright)), 28.0 / pixel_um + 1.0)
    return float(needle - hole_c)


def metrics(pred: Array, true: Array) -> dict[str, float]:
    """Pearson r, spread ratio and MAE (µm), pooled over what is given."""
    p, t = pred.ravel(), true.ravel()
    r = float(np.corrcoef(p, t)[0, 1]) if p.std() > 0 and t.std() > 0 else 0.0
    near = np.abs(t) <= 10.0  # near the alignment windows (7.5 / 17.5 um), where it matters
    return {
        "r": round(r, 4),
        "spread": round(float(p.std() / t.std()), 4),
        "mae_um": round(float(np.abs(p - t).mean()), 3),
        "mae_near_um": round(float(np.abs(p - t)[near].mean()), 3) if near.any() else math.nan,
    }


def fit_centroid(
    imgs: Array, truth: Array, tip_rows: int, pixel_um: float, n_train: int
) -> dict[str, Any]:
    raw = np.asarray(
        [[centroid_raw(imgs[i, k], tip_rows, pixel_um) for k in range(2)] for i in range(len(imgs))]
    )
    pred = np.empty_like(truth)
    consts = []
    for k in range(2):
        a = np.stack([raw[:n_train, k], np.ones(n_train)], axis=1)
        coef, *_ = np.linalg.lstsq(a, truth[:n_train, k], rcond=None)
        pred[:, k] = coef[0] * raw[:, k] + coef[1]
        consts.append([round(float(c), 4) for c in coef])
    return {"pred": pred, "constants": consts}


def fit_cnn(
    imgs: Array,
    truth: Array,
    geometry: tuple[int, float],
    n_train: int,
    epochs: int,
    stride: int,
    seed: int,
) -> dict[str, Any]:
    """Train the keypoint CNN on both cameras' windows; predictions for every state."""
    import torch
    from torch import nn

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    x = imgs.copy()
    x[:, 1] = x[:, 1, :, ::-1]  # camera 2: image right is -y; mirrored, right is +y
    x = (x - x.mean(axis=(2, 3), keepdims=True)) / (x.std(axis=(2, 3), keepdims=True) + 1e-3)
    scale = float(np.abs(truth[:n_train]).max()) or 1.0
    xs: Any = torch.from_numpy(x.reshape(-1, 1, *x.shape[2:]).astype(np.float32))
    ys = torch.from_numpy((truth.reshape(-1) / scale).astype(np.float32))

    tip_rows, pixel_um = geometry
    split = -(-tip_rows // stride)  # the first feature row of the hole window

    class KeypointNet(nn.Module):
        """Two heatmaps; soft-argmax of the needle's over the tip window, of the hole's over
        the hole window; the error is linear in the two expected columns."""

        def __init__(self) -> None:
            super().__init__()
            self.body = nn.Sequential(
                nn.Conv2d(1, 16, 5, stride=stride, padding=2),
                nn.ReLU(),
                nn.Conv2d(16, 16, 3, padding=1),
                nn.ReLU(),
                nn.Conv2d(16, 2, 3, padding=1),
            )
            self.log_temp = nn.Parameter(torch.tensor(1.5))
            self.head = nn.Linear(2, 1)
            # start from the geometry: a normalised column is half the width in pixels
            k = imgs.shape[-1] / 2 * pixel_um / scale
            with torch.no_grad():
                self.head.weight.copy_(torch.tensor([[k, -k]]))
                self.head.bias.zero_()

        def _ex(self, maps: torch.Tensor) -> torch.Tensor:
            b, h, w = maps.shape
            prob = torch.softmax(maps.reshape(b, h * w) * self.log_temp.exp(), dim=-1)
            cols = torch.linspace(-1.0, 1.0, w)
            return (prob.reshape(b, h, w).sum(dim=1) * cols).sum(dim=-1)

        def forward(self, img: torch.Tensor) -> torch.Tensor:
            maps = self.body(img)
            ex = torch.stack([self._ex(maps[:, 0, :split]), self._ex(maps[:, 1, split:])], 1)
            out: torch.Tensor = self.head(ex).squeeze(-1)
            return out

    net = KeypointNet()
    n_tr = 2 * n_train
    steps = max(1, epochs * math.ceil(n_tr / 64))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    step = 0
    while step < steps:
        order: Any = torch.randperm(n_tr, generator=gen)
        for idx in order.split(64):
            if step >= steps:
                break
            loss: Any = nn.functional.smooth_l1_loss(net(xs[idx]), ys[idx], beta=0.02)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
    train_s = time.perf_counter() - t0
    with torch.no_grad():
        pred = torch.cat([net(b) for b in xs.split(256)]).numpy().reshape(-1, 2) * scale
    return {"pred": pred, "steps": steps, "train_s": round(train_s, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=2000)
    ap.add_argument("--err-range-um", type=float, default=40.0)
    ap.add_argument("--test-share", type=float, default=0.2)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-cnn", action="store_true", help="only the centroid readout")
    ap.add_argument("--cache", help="an .npz file: the rendered states are kept there and reused")
    args = ap.parse_args()
    if not args.no_cnn:
        # torch and its compiler stack (which the optimiser imports) before MuJoCo's GL
        # stack: torch._dynamo loaded after Mesa's LLVM crashes the process.
        import torch._dynamo  # noqa: F401
    t0 = time.perf_counter()
    data = load_or_render(args.cache, args.states, args.err_range_um, args.seed)
    n_test = max(2, round(args.states * args.test_share))
    n_train = args.states - n_test
    truth = data["truth"]
    print(
        f"{args.states} states ({n_train} train, {n_test} held out), true error uniform in "
        f"+-{args.err_range_um:g} um per axis; rendered in {time.perf_counter() - t0:.0f} s"
    )
    print(
        f"cost per cycle: ROI pair (512 px readout + crop) {data['ms_roi']:.1f} ms; "
        f"today's 128 px frame pair {data['ms_view']:.1f} ms"
    )
    figures: dict[str, Any] = {
        "states": args.states,
        "train": n_train,
        "test": n_test,
        "err_range_um": args.err_range_um,
        "ms_roi_pair": round(data["ms_roi"], 2),
        "ms_view_pair": round(data["ms_view"], 2),
    }
    test = slice(n_train, None)
    for name, key, idx, stride in (("ROI 1.95 um/px", "roi", 0, 2), ("112 px view", "view", 1, 1)):
        imgs, p = data[key], data["pixel_um"][idx]
        shape = "x".join(str(s) for s in imgs.shape[2:])
        c = fit_centroid(imgs, truth, data["tip_rows"][idx], p, n_train)
        m = metrics(c["pred"][test], truth[test])
        figures[f"{key}_centroid"] = {**m, "constants": c["constants"]}
        print(f"{name} ({shape} px, {p:.2f} um/px) centroid: {_line(m)}")
        if not args.no_cnn:
            cnn = fit_cnn(
                imgs, truth, (data["tip_rows"][idx], p), n_train, args.epochs, stride, args.seed
            )
            m = metrics(cnn["pred"][test], truth[test])
            figures[f"{key}_cnn"] = {**m, "steps": cnn["steps"], "train_s": cnn["train_s"]}
            print(
                f"{name} ({shape} px, {p:.2f} um/px) cnn: {_line(m)}; {cnn['steps']} steps "
                f"in {cnn['train_s']} s"
            )
    print("targets (issue 25): r >= 0.95, spread >= 80%, MAE <= 1.5 um")
    figures["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(figures))


def _line(m: dict[str, float]) -> str:
    return (
        f"r {m['r']:.3f}, spread {100 * m['spread']:.0f}%, MAE {m['mae_um']:.2f} um "
        f"({m['mae_near_um']:.2f} um where |error| <= 10 um)"
    )


if __name__ == "__main__":
    main()
