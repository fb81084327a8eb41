"""The classical baseline of the vision mode (issue 25 §3): hand-made image statistics + a tree.

What a learned proposer in ``--observation vision`` must beat. From each row of a ``datagen``
set: the text state the vision prompt shows (every gate variable except the spec's image
variables), then per view its mean brightness and a sharpness statistic (the 99.5th percentile
of horizontal gradients over the mean brightness), and, where the set carries the ROI images
(``datagen --roi``), per camera the lateral distance in pixels between the needle's dark
intensity centroid in the tip window and the hole's bright centroid in the hole window
(``benchmarks/vision_roi_probe.py``'s centroid reader; the ROI's columns are shared, so this is
the offset at 1.95 µm per pixel), and its magnitude. A depth-limited
decision tree (scikit-learn) is fitted on the train split and scored on ``--split``: exact
match, macro-F1 and per-function accuracy, with and without the ROI statistics.

    python benchmarks/vision_baseline.py --data DIR [--split test] [--depth 8]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the ROI probe's centroid reader

Array = Any


def _sharpness(grey: Array) -> float:
    dx = np.abs(np.diff(grey, axis=1))
    return float(np.percentile(dx, 99.5) / (grey.mean() + 0.02 * 255))


def _roi_offset(img: Array, tip_rows: int, pixel_um: float) -> float:
    """Needle column minus hole column (pixels): the ROI probe's centroid reader."""
    from vision_roi_probe import _lum, centroid_raw  # benchmarks/ on the path (run from there)

    return centroid_raw(_lum(img), tip_rows, pixel_um)


def features(
    row: dict[str, Any], spec: Any, roi: bool, tip_rows: int, pixel_um: float = 1.953125
) -> list[float]:
    state = json.loads(row["state"])
    free = set(spec.task.image_variables)
    out: list[float] = []
    for v in spec.gate_variables:
        if v.name in free:
            continue
        value = state.get(v.name)
        if isinstance(value, int | float):  # bool included
            out.append(float(value))
        else:
            values = list(getattr(v, "values", None) or [])
            out.append(float(values.index(value)) if value in values else -1.0)
    images = [np.asarray(im.convert("RGB")) for im in row["images"]]
    for img in images[:2]:
        grey = img.astype(np.float64).mean(axis=-1)[1:]  # row 0: the frame stamp
        out += [float(grey.mean()), _sharpness(grey)]
    if roi:
        for img in images[2:4]:
            off = _roi_offset(img, tip_rows, pixel_um) if img.max() > 3 else 0.0
            off = 0.0 if np.isnan(off) else off
            out += [off, abs(off)]  # |offset|: the window is one threshold per axis
    return out


def main() -> None:
    import datasets
    from sklearn.metrics import f1_score  # type: ignore[import-untyped]
    from sklearn.tree import DecisionTreeClassifier  # type: ignore[import-untyped]

    from medvla_policy.roi import ROI_SENSOR_SIZE, RoiLayout
    from medvla_safety.runtime.spec import load_spec

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--depth", type=int, default=8)
    args = ap.parse_args()
    ds = datasets.load_from_disk(f"{args.data}/dataset")
    spec = load_spec(ds["train"][0]["spec_id"])
    (tip, _), _ = RoiLayout().windows(*ROI_SENSOR_SIZE)
    tip_rows = tip.stop - tip.start
    has_roi = bool(ds["train"][0].get("roi_version"))
    result: dict[str, Any] = {"data": args.data, "split": args.split, "depth": args.depth}
    for name, roi in [("views", False), ("views+roi", True)][: 2 if has_roi else 1]:
        xs = {s: [features(r, spec, roi, tip_rows) for r in ds[s]] for s in ("train", args.split)}
        ys = {s: [r["label"] for r in ds[s]] for s in ("train", args.split)}
        tree = DecisionTreeClassifier(max_depth=args.depth, random_state=0)
        tree.fit(np.asarray(xs["train"]), ys["train"])
        pred = tree.predict(np.asarray(xs[args.split]))
        truth = ys[args.split]
        per = {
            f: float(np.mean([p == f for p, t in zip(pred, truth, strict=True) if t == f]))
            for f in sorted(set(truth))
        }
        result[name] = {
            "exact_match": float(np.mean([p == t for p, t in zip(pred, truth, strict=True)])),
            "macro_f1": float(f1_score(truth, pred, average="macro")),
            "per_function_accuracy": per,
            "rows": len(truth),
        }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
