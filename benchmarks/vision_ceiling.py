"""How much of a ``--observation vision`` set can be decided from views of a given resolution.

In vision mode a model reads exposure, focus and the needle-hole error off the two views. A
reader whose estimate of each lies within ``±δ`` of the truth can only be sure of a row's label
when the expert's choice is the same for every state in that box. This script counts, for a
split, the share of rows whose label is constant over the box (17 points along each offset
axis, 3 along exposure and focus; the spec-driven expert with the spec's F(s)), for the offset
precision given in pixels of a view of ``--px`` pixels (the views show a 1.0 mm field) and
fixed precisions of exposure and focus. A row outside that share is not always missed: a
reader with unbiased noise gets it right by chance, so the script also simulates one
(Gaussian noise of ``σ`` on each image variable, ``--draws`` draws per row) and reports its
expected exact match. Neither is a model. About 2 minutes for 587 rows on one core.

    python benchmarks/vision_ceiling.py --data /tmp/vision/d128 --split test --px 112
"""

from __future__ import annotations

import argparse
import itertools
import json
from typing import Any

FIELD_UM = 1000.0  # the microscope's field of view (sim/medvla_sim/__init__.py)
#: Points of the box checked along each offset axis (finer than the window, so no threshold
#: crossing between two of them is missed at the precisions below).
_GRID = tuple(i / 8 for i in range(-8, 9))


def _label(spec: Any, state: dict[str, Any]) -> str:
    from medvla_policy.scripted import decide
    from medvla_safety.runtime.loop import ProposerInput

    obs = ProposerInput.for_state(state, spec)
    return decide(obs, spec).function


def decidable_share(
    rows: list[dict[str, Any]], spec: Any, d_um: float, d_exposure: float, d_focus: float
) -> tuple[float, dict[str, float]]:
    """Share of rows whose label holds over the ``±δ`` box, overall and by label."""
    deltas = {"exposure": d_exposure, "focus": d_focus, "err_x_um": d_um, "err_y_um": d_um}
    ok_by: dict[str, list[int]] = {}
    for row in rows:
        state = json.loads(row["state"])
        label = row["label"]
        same = True
        for signs in itertools.product(
            *(_GRID if d_um and name.endswith("_um") else (-1, 0, 1) for name in deltas)
        ):
            s = dict(state)
            for (name, d), sign in zip(deltas.items(), signs, strict=True):
                if isinstance(s.get(name), int | float) and not isinstance(s.get(name), bool):
                    s[name] = float(s[name]) + sign * d
            if _label(spec, s) != label:
                same = False
                break
        ok_by.setdefault(label, []).append(int(same))
    total = sum(sum(v) for v in ok_by.values()) / max(1, sum(len(v) for v in ok_by.values()))
    return total, {k: sum(v) / len(v) for k, v in sorted(ok_by.items())}


def noisy_reader_em(
    rows: list[dict[str, Any]],
    spec: Any,
    s_um: float,
    s_exposure: float,
    s_focus: float,
    draws: int,
    seed: int = 0,
) -> float:
    """Expected exact match of a reader with Gaussian errors of the given deviations."""
    import random

    rng = random.Random(seed)
    sigmas = {"exposure": s_exposure, "focus": s_focus, "err_x_um": s_um, "err_y_um": s_um}
    hits = 0
    for row in rows:
        state = json.loads(row["state"])
        for _ in range(draws):
            s = dict(state)
            for name, sd in sigmas.items():
                if isinstance(s.get(name), int | float) and not isinstance(s.get(name), bool):
                    s[name] = float(s[name]) + rng.gauss(0.0, sd)
            hits += _label(spec, s) == row["label"]
    return hits / max(1, len(rows) * draws)


def main() -> None:
    """Print the decidable share for a few offset precisions."""
    import datasets

    from medvla_safety.runtime.spec import load_spec

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--px", type=int, default=112, help="view side the model sees (pixels)")
    ap.add_argument("--exposure", type=float, default=0.01, help="exposure precision")
    ap.add_argument("--focus", type=float, default=0.02, help="focus precision")
    ap.add_argument("--draws", type=int, default=20, help="noisy-reader draws per row")
    a = ap.parse_args()
    rows = list(datasets.load_from_disk(f"{a.data}/dataset")[a.split].remove_columns("images"))
    spec = load_spec(str(rows[0]["spec_id"]))
    px_um = FIELD_UM / a.px
    print(f"{len(rows)} {a.split} rows; {a.px} px views: {px_um:.1f} um per pixel")
    print(f"exposure +-{a.exposure}, focus +-{a.focus}")
    for label, (d_um, d_e, d_f) in {
        "exact reader": (0.0, 0.0, 0.0),
        "offset +-1 um only": (1.0, 0.0, 0.0),
        "offset +-2 um (the spec's perception bound) only": (2.0, 0.0, 0.0),
        "exposure and focus only": (0.0, a.exposure, a.focus),
        **{
            f"offset +-{k} px ({k * px_um:.1f} um), exposure, focus": (
                k * px_um,
                a.exposure,
                a.focus,
            )
            for k in (0.25, 0.5, 1.0)
        },
    }.items():
        share, by = decidable_share(rows, spec, d_um, d_e, d_f)
        detail = ", ".join(f"{k} {v:.0%}" for k, v in by.items() if v < 1)
        print(f"{label:55s} {share:6.1%}  ({detail or 'all labels 100%'})")
    print(f"noisy reader (Gaussian; exposure sigma {a.exposure}, focus sigma {a.focus}): EM")
    for k in (0.1, 0.25, 0.5, 1.0):
        em = noisy_reader_em(rows, spec, k * px_um, a.exposure, a.focus, a.draws)
        print(
            f"  offset sigma {k} px ({k * px_um:.1f} um), exposure {a.exposure}, "
            f"focus {a.focus}: {em:.1%}"
        )


if __name__ == "__main__":
    main()
