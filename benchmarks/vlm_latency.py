"""CPU decision latency of the tiny Qwen2.5-VL: constraint ``off`` vs ``state``, same run.

Builds the tiny random-weight model (medvla_policy.model.tiny.make_tiny_vlm) in a temporary folder,
then, for a set of states with different F(s_t), times full decisions (prompt building, image
preprocessing, generation, decoding, kernel parse) with both modes.

A random model under the grammar stops when the grammar ends, while unconstrained it runs to
its token budget, so raw decision times compare different amounts of work. The headline
ratio therefore forces the unconstrained run to generate exactly as many tokens as the
constrained one did for the same state (min_new_tokens = max_new_tokens = n): the difference
is the cost of constraining. Raw times are printed too.

Usage:
    python benchmarks/vlm_latency.py [--repeats 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _num(meta: Mapping[str, object], key: str) -> float:
    value = meta[key]
    assert isinstance(value, int | float), (key, value)
    return float(value)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="timed decisions per state and mode")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = ap.parse_args()

    import numpy as np
    import torch

    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.model.tiny import make_tiny_vlm
    from medvla_safety.runtime.loop import ProposerInput
    from medvla_safety.runtime.spec import load_spec

    torch.set_num_threads(args.threads)
    spec = load_spec("electrode-implantation-v1")
    base = spec.example_state()
    ready = dict(base, camera_ok=True, range_initialized=True, exposure=0.5, focus=0.8)
    states = {
        "camera-down": base,
        "misaligned": dict(ready, err_x_um=40.0, err_y_um=-12.0),
        "aligned (all 7)": dict(ready, err_x_um=1.0, err_y_um=-2.0),
        "latched": dict(ready, estop_latched=True, phase="halted"),
    }
    rng = np.random.default_rng(0)
    images = tuple(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(2))

    with tempfile.TemporaryDirectory() as tmp:
        path = make_tiny_vlm(Path(tmp) / "tiny")
        state_p = HFVisionLanguageProposer(model_path=path, constraint="state", device="cpu")
        model, processor = state_p.model, state_p.processor

        def obs(i: int, state: dict[str, object]) -> ProposerInput:
            return ProposerInput.for_state(
                state,
                spec,
                observation_id=i,
                images=images,
                instruction="Insert the needle through the electrode hole.",
            )

        first = state_p.propose(obs(0, base))
        prompt_tokens = first.meta["prompt_tokens"]
        text_only = ProposerInput.for_state(
            base, spec, instruction="Insert the needle through the electrode hole."
        )
        text_tokens = state_p.propose(text_only).meta["prompt_tokens"]

        rows = []
        oid = 1
        for name, state in states.items():
            for _ in range(2):  # warm-up
                state_p.propose(obs(oid, state))
                oid += 1
            n_tokens = int(_num(state_p.propose(obs(oid, state)).meta, "new_tokens"))
            oid += 1
            forced = HFVisionLanguageProposer(
                model=model, processor=processor, constraint="off", device="cpu",
                max_new_tokens=n_tokens, min_new_tokens=n_tokens,
            )  # fmt: skip
            free = HFVisionLanguageProposer(
                model=model, processor=processor, constraint="off", device="cpu"
            )
            for p in (forced, free):
                p.propose(obs(oid, state))
                oid += 1
            t_state: list[float] = []
            t_forced: list[float] = []
            t_free: list[float] = []
            n_free = 0
            for _ in range(args.repeats):
                # Interleaved, so load from other processes hits every mode alike.
                r = state_p.propose(obs(oid, state))
                assert r.function in spec.allowed(state), (name, r.raw)
                assert int(_num(r.meta, "new_tokens")) == n_tokens  # greedy: same every time
                t_state.append(_num(r.meta, "latency_s"))
                t_forced.append(_num(forced.propose(obs(oid + 1, state)).meta, "latency_s"))
                rf = free.propose(obs(oid + 2, state))
                t_free.append(_num(rf.meta, "latency_s"))
                n_free = int(_num(rf.meta, "new_tokens"))
                oid += 3
            rows.append((name, len(spec.allowed(state)), n_tokens, t_state, t_forced, t_free,
                         n_free))  # fmt: skip

    print(
        f"tiny Qwen2.5-VL on CPU ({args.threads} thread(s)), two 480x640 views, "
        f"{args.repeats} interleaved decisions per cell; times in seconds, min (median)"
    )
    print(f"prompt length: {prompt_tokens} tokens with both images ({text_tokens} text-only)")
    print(
        f"{'state':<17}{'|F|':>4}{'tokens':>7}{'state':>16}{'off, same tokens':>18}"
        f"{'ratio':>7}{'off, free':>16}{'tokens':>7}"
    )

    def cell(xs: list[float]) -> str:
        return f"{min(xs):.3f} ({statistics.median(xs):.3f})"

    ratios_min, ratios_med = [], []
    for name, nf, n, ts, tf, tfree, nfree in rows:
        ratios_min.append(min(ts) / min(tf))
        ratios_med.append(statistics.median(ts) / statistics.median(tf))
        print(
            f"{name:<17}{nf:>4}{n:>7}{cell(ts):>16}{cell(tf):>18}{min(ts) / min(tf):>7.3f}"
            f"{cell(tfree):>16}{nfree:>7}"
        )
    r_min, r_med = statistics.median(ratios_min), statistics.median(ratios_med)
    print(
        f"constraint overhead, state vs off at equal tokens (median over states): "
        f"{100 * (r_min - 1):+.1f}% on min times, {100 * (r_med - 1):+.1f}% on medians "
        f"(target <= +10%)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
