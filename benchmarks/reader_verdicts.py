"""Tell a reader model's misreadings from its wrong decisions, in an ``evaluate`` JSON.

For each wrong reply of a model trained with the learned ROI reader (``train --roi-reader``),
the expert's decision (:func:`medvla_policy.scripted.decide`) on the row's state with the image
variables replaced by what the reader's line *says* (its tolerance words: too dark / fine /
too bright, blurred / sharp, aligned / not) is the reply a perfect decision module would give
on that reading. A wrong reply equal to it follows a wrong verdict of the reader; any other is
the model's own. Rows whose line is ``unreadable`` (camera faults) are counted apart.

    python benchmarks/reader_verdicts.py models/q25-1m-reader5/eval-test.json data-roi test \\
        models/q25-1m-reader5/eval-train.json data-fresh7 train

Each (evaluation, set, split) triple prints one line.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Values of the image variables on the side of the limits each of the line's words says.
_EXPOSURE = {"too dark": 0.0, "too bright": 1.0, "brightness is fine": 0.5}
_FOCUS = {"blurred": 0.0, "sharp": 1.0}


def verdict_state(state: Mapping[str, Any], line: str) -> dict[str, Any] | None:
    """The row's state with its image variables on the sides the line's words say (None: no words).

    Example:
        >>> line = ("roi reading: exposure 0.59, brightness is fine; focus 0.48, blurred; "
        ...         "err_x_um = 64.9, err_y_um = -95.1, needle is not aligned")
        >>> s = verdict_state({"camera_ok": True, "focus": 0.9}, line)
        >>> s["focus"], s["exposure"], s["err_x_um"] > 7.5
        (0.0, 0.5, True)
        >>> verdict_state({}, "roi reading: unreadable") is None
        True
    """
    words = [
        w.split(", ", 1)[1] for w in line.removeprefix("roi reading: ").split("; ") if ", " in w
    ]
    exposure = next((_EXPOSURE[w] for w in words if w in _EXPOSURE), None)
    focus = next((_FOCUS[w] for w in words if w in _FOCUS), None)
    if exposure is None or focus is None:
        return None
    aligned = "needle is aligned" in line
    offset = 0.0 if aligned else 1000.0
    return {**state, "exposure": exposure, "focus": focus, "err_x_um": offset, "err_y_um": offset}


def classify(evaluation: Mapping[str, Any], rows: Mapping[str, Mapping[str, Any]]) -> Counter[str]:
    """The evaluation's mistakes: ``follows the reader``, ``the model's own``, ``unreadable``."""
    from medvla_policy.scripted import decide
    from medvla_safety.runtime.loop import ProposerInput
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec(str(evaluation["spec"]["id"]))
    counts: Counter[str] = Counter()
    for m in evaluation["mistakes"]:
        row = rows[str(m["id"])]
        state = json.loads(row["state"]) if isinstance(row["state"], str) else dict(row["state"])
        words = verdict_state(state, str(m.get("reading") or ""))
        if words is None:
            counts["unreadable"] += 1
            continue
        implied = decide(ProposerInput.for_state(words, spec), spec).function
        counts["follows the reader" if implied == m["function"] else "the model's own"] += 1
    return counts


def main(argv: list[str] | None = None) -> None:
    """Print one line per (evaluation, set, split)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("triples", nargs="+", help="EVAL.json DATA SPLIT, repeated")
    args = parser.parse_args(argv)
    if len(args.triples) % 3:
        parser.error("give EVAL.json DATA SPLIT triples")
    import datasets

    for i in range(0, len(args.triples), 3):
        path, data, split = args.triples[i : i + 3]
        evaluation = json.loads(Path(path).read_text(encoding="utf-8"))
        table = datasets.load_from_disk(str(Path(data) / "dataset"))[split]
        rows = {str(r["id"]): r for r in table}
        counts = classify(evaluation, rows)
        n = len(evaluation["mistakes"])
        print(f"{path}: {n} wrong of {evaluation['metrics']['samples']}; "
              + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))  # fmt: skip


if __name__ == "__main__":
    main()
