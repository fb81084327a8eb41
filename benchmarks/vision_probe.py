"""Probe what a from-scratch vision tower reads off the views (no language model).

Trains only Qwen2.5-VL's vision tower (the ``1m`` or ``5m`` size) and the auxiliary head of
:mod:`medvla_policy.model.vision_aid` to regress the image variables (exposure, focus, needle
offset) of a ``--observation vision`` set, then scores the test split two ways: the error of each
variable in its own units, and the **decision accuracy**: the expert's choice in the row's state
with the image variables replaced by the tower's estimates, against the row's label (what a model
whose language half reasons perfectly could reach with this vision readout).

    python benchmarks/vision_probe.py --data /tmp/vision/d128 --image-px 112 --stem conv \\
        --epochs 4 --threads 1

Compare stems (``patch``, ``conv``, ``highpass``), patch sides (``--patch-px 8``) and view sizes
(``--image-px 56``, ``112``) on the same set; one run prints one row.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any


def _inverse(z: float, unit: str | None) -> float:
    from medvla_policy.model.vision_aid import UM_SCALE

    if unit == "um":
        return math.copysign(math.expm1(abs(z)) * UM_SCALE, z)
    return z


def _evaluate(
    model: Any,
    predict: Any,
    test: tuple[Any, Any, Any, Any],
    test_rows: Any,
    spec: Any,
    units: dict[str, Any],
) -> tuple[dict[str, float], int, dict[str, list[int]]]:
    """The head's errors per variable; the scripted decision on its readings (hits, by label)."""
    import torch

    from medvla_policy.scripted import decide
    from medvla_safety.runtime.loop import ProposerInput

    te_pix, te_grid, te_t, te_m = test
    c = model.config
    model.eval()
    preds = []
    with torch.no_grad():
        for i in range(0, len(te_pix), 32):
            preds.append(predict(te_pix[i : i + 32], te_grid[i : i + 32]))
    pred = torch.cat(preds)
    mean, std = torch.tensor(c.aux_mean), torch.tensor(c.aux_std)
    z_pred, z_true = pred * std + mean, te_t * std + mean
    errors: dict[str, float] = {}
    for j, name in enumerate(c.aux_names):
        live = te_m[:, j] > 0
        e = [
            abs(_inverse(float(p), units[name]) - _inverse(float(t), units[name]))
            for p, t in zip(z_pred[live, j], z_true[live, j], strict=True)
        ]
        near = [
            x
            for x, t in zip(e, z_true[live, j], strict=True)
            if abs(_inverse(float(t), units[name])) <= 30
        ]
        errors[f"{name} MAE"] = sum(e) / max(1, len(e))
        if units[name] == "um":
            errors[f"{name} MAE within 30 um"] = sum(near) / max(1, len(near))
    hits = 0
    by: dict[str, list[int]] = {}
    for i, row in enumerate(test_rows.remove_columns("images")):
        state = json.loads(row["state"])
        for j, name in enumerate(c.aux_names):
            if te_m[i, j] > 0:
                state[name] = _inverse(float(z_pred[i, j]), units[name])
        obs = ProposerInput.for_state(state, spec)
        ok = int(decide(obs, spec).function == row["label"])
        hits += ok
        by.setdefault(str(row["label"]), []).append(ok)
    return errors, hits, by


def main() -> None:
    """Train the tower and the head, print one row of figures (and JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--image-px", type=int, default=112)
    ap.add_argument("--stem", default="patch", choices=("patch", "conv", "highpass"))
    ap.add_argument("--patch-px", type=int, default=None)
    ap.add_argument("--size", default="1m")
    ap.add_argument("--epochs", type=float, default=4.0)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--max-samples", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the figures here")
    a = ap.parse_args()

    import datasets
    import torch

    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    from medvla_policy.model import vision_aid
    from medvla_policy.train.backbones import build_backbone
    from medvla_policy.train.run import TrainConfig, _with_aids
    from medvla_safety.runtime.spec import load_spec

    dsd = datasets.load_from_disk(f"{a.data}/dataset")
    train_rows, test_rows = dsd["train"], dsd["test"]
    if a.max_samples:
        train_rows = train_rows.select(range(min(a.max_samples, len(train_rows))))
    spec = load_spec(str(train_rows[0]["spec_id"]))
    built = build_backbone(
        "qwen2.5-vl", a.size, ["a b c"] * 4, image_px=a.image_px, seed=a.seed, patch_px=a.patch_px
    )
    cfg = TrainConfig(
        data=a.data, out="-", size=a.size, vision_stem=a.stem, aux_loss=1.0, image_px=a.image_px
    )
    model = _with_aids(cfg, built.model, built.processor, train_rows)
    c = model.config
    units = {n: getattr(spec.variables.get(n), "unit", None) for n in c.aux_names}
    visual, head = model.model.visual, model.aux_head
    params = [*visual.parameters(), *head.parameters()]
    n_params = sum(p.numel() for p in params)

    def encode(rows: Any) -> tuple[list[Any], list[Any], Any, Any]:
        pix, grids = [], []
        for ims in rows["images"]:
            out = built.processor.image_processor(
                images=[im.convert("RGB") for im in ims], return_tensors="pt"
            )
            pix.append(out["pixel_values"])
            grids.append(out["image_grid_thw"])
        t, m, _ = vision_aid.aux_targets(
            [{"state": s} for s in rows["state"]], c.aux_names, units, (c.aux_mean, c.aux_std)
        )
        return pix, grids, torch.tensor(t), torch.tensor(m)

    t0 = time.perf_counter()
    tr_pix, tr_grid, tr_t, tr_m = encode(train_rows)
    te_pix, te_grid, te_t, te_m = encode(test_rows)
    encode_s = time.perf_counter() - t0

    def predict(pix: list[Any], grid: list[Any]) -> Any:
        feats = visual(torch.cat(pix), grid_thw=torch.cat(grid)).pooler_output
        return head(feats.view(len(pix), c.aux_views * c.aux_tokens, -1))

    opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=0.0)
    n = len(tr_pix)
    steps = max(1, round(a.epochs * n / a.batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=steps, pct_start=0.05)
    gen = torch.Generator().manual_seed(a.seed)
    order: list[int] = []
    model.train()
    t0 = time.perf_counter()
    first = last = float("nan")
    for step in range(steps):
        if len(order) < a.batch_size:
            order += torch.randperm(n, generator=gen).tolist()
        idx, order = order[: a.batch_size], order[a.batch_size :]
        pred = predict([tr_pix[i] for i in idx], [tr_grid[i] for i in idx])
        m = tr_m[idx]
        loss = (((pred - tr_t[idx]) ** 2) * m).sum() / m.sum().clamp(min=1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step == 0:
            first = float(loss.detach())
        last = float(loss.detach())
    train_s = time.perf_counter() - t0

    errors, hits, by = _evaluate(
        model, predict, (te_pix, te_grid, te_t, te_m), test_rows, spec, units
    )
    figures = {
        "stem": a.stem,
        "patch_px": a.patch_px or 14,
        "image_px": a.image_px,
        "tokens_per_view": c.aux_tokens,
        "size": a.size,
        "parameters": n_params,
        "train_rows": n,
        "steps": steps,
        "epochs": a.epochs,
        "loss": [round(first, 4), round(last, 4)],
        "encode_s": round(encode_s, 1),
        "train_s": round(train_s, 1),
        "decision_accuracy": hits / len(test_rows),
        "by_label": {k: sum(v) / len(v) for k, v in sorted(by.items())},
        **{k: round(v, 4) for k, v in errors.items()},
    }
    print(json.dumps(figures))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(figures, f, indent=2)


if __name__ == "__main__":
    main()
