"""Latency per decision of a trained proposer on the CPU: ``generate`` vs speculative decoding.

Loads a model folder written by ``medvla-safety train`` twice over the same weights — the old
path (``speculative=off``: transformers ``generate``) and the new one (``speculative=auto``:
n-gram drafts verified by the model, :mod:`medvla_policy.model.speculative`) — and asks both every
row of a test split, interleaved so that load from other processes hits both alike. For each
decision it times the stages: prompt building (text), the processor (tokens and image
tensors), decoding (prefill and steps), and the gate's check of the reply; it prints
mean / p50 / p95 per path, the ratio, the forwards per decision, and whether the replies are
identical (they must be: the speculative path is greedy decoding's output).

``--constraint state`` (or ``syntax``) runs both paths under the grammar: the old one is
``generate`` with the xgrammar mask at every step (:class:`medvla_policy.model.constrained.
GrammarLogitsProcessor`), the new one speculative decoding that checks each draft against
the grammar's greedy choice (:class:`medvla_policy.model.constrained.GreedyGrammarChooser`); it also
prints how often the new path had to build the mask.

Usage:
    python benchmarks/learned_latency.py --model DIR --data DIR [--rows 100] [--threads 1]
        [--constraint off|syntax|state]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _stats(xs: list[float]) -> str:
    xs = sorted(xs)
    p95 = xs[min(len(xs) - 1, round(0.95 * (len(xs) - 1)))]
    return (
        f"{1000 * statistics.mean(xs):7.1f} {1000 * statistics.median(xs):7.1f} {1000 * p95:7.1f}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", required=True, help="a model folder from medvla-safety train")
    ap.add_argument("--data", required=True, help="the datagen folder it was trained on")
    ap.add_argument("--split", default="test")
    ap.add_argument("--rows", type=int, default=100, help="rows of the split to ask")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument(
        "--constraint", default="off", choices=("off", "syntax", "state"), help="both paths"
    )
    args = ap.parse_args()

    import datasets
    import torch

    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.prompt import prompt_for
    from medvla_safety.runtime.gate import Gate, quiet_gate_log
    from medvla_safety.runtime.spec import load_spec

    torch.set_num_threads(args.threads)
    rows = datasets.load_from_disk(str(Path(args.data) / "dataset"))[args.split]
    rows = rows.select(range(min(args.rows, len(rows))))
    spec = load_spec(str(rows[0]["spec_id"]))
    with quiet_gate_log():
        gate = Gate.from_spec(spec, allow_unverified=True)
    old = HFVisionLanguageProposer(
        model_path=args.model, constraint=args.constraint, device="cpu", speculative="off"
    )
    new = HFVisionLanguageProposer(
        model=old.model, processor=old.processor, constraint=args.constraint, device="cpu",
        prompt_version=old.prompt_version, observation=old.observation_mode,
    )  # fmt: skip
    assert new.speculative, "this model type has no speculative path"
    paths = {"generate (old)": old, "speculative (new)": new}
    times: dict[str, dict[str, list[float]]] = {
        k: {s: [] for s in ("prompt", "processor", "decode", "gate", "total")} for k in paths
    }
    forwards: dict[str, list[int]] = {k: [] for k in paths}
    tokens: list[int] = []
    masked: list[int] = []
    same = 0
    obs = [observation_for(r, spec) for r in rows]
    for p in paths.values():  # warm-up (kernels, the drafter's seed)
        p.propose(obs[0])
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    for o in obs:
        raws = []
        for name, p in paths.items():
            t0 = time.perf_counter()
            p.prompt_inputs(o)  # text and processor; the text alone is timed next
            t_inputs = time.perf_counter() - t0
            t1 = time.perf_counter()
            prompt_for(
                o, version=p.prompt_version, observation_mode=p.observation_mode, bounds=p.bounds
            )
            t_prompt = time.perf_counter() - t1
            reply = p.propose(o)
            t2 = time.perf_counter()
            gate.evaluate({**o.state, "timestamp": gate.clock()}, reply.raw)
            t_gate = time.perf_counter() - t2
            decode = float(reply.meta["generate_s"])  # type: ignore[arg-type]
            total = float(reply.meta["latency_s"])  # type: ignore[arg-type]
            cell = times[name]
            cell["prompt"].append(t_prompt)
            cell["processor"].append(max(0.0, t_inputs - t_prompt))
            cell["decode"].append(decode)
            cell["gate"].append(t_gate)
            cell["total"].append(total + t_gate)
            forwards[name].append(int(reply.meta.get("forwards", reply.meta["new_tokens"])))  # type: ignore[call-overload]
            raws.append(reply.raw)
        tokens.append(int(reply.meta["new_tokens"]))  # type: ignore[call-overload]
        masked.append(int(reply.meta.get("grammar_masked_steps", 0)))  # type: ignore[call-overload]
        same += raws[0] == raws[1]
    wall = time.perf_counter() - t_start
    load1 = os.getloadavg()

    n = len(obs)
    print(
        f"{args.model} on the CPU ({args.threads} thread(s)), constraint={args.constraint}, "
        f"{n} rows of {args.split}, interleaved; load average {load0[0]:.1f} -> "
        f"{load1[0]:.1f} (1 min), wall {wall:.0f} s"
    )
    mean_tokens = statistics.mean(tokens)
    print(f"new tokens per decision: mean {mean_tokens:.1f}; identical replies: {same}/{n}")
    if args.constraint != "off":
        print(
            f"new path: the mask built at {sum(masked)} of {sum(tokens)} positions "
            f"({sum(masked) / max(1, sum(tokens)):.1%}); elsewhere the model's own argmax was "
            "in the grammar"
        )
    print(f"{'ms per decision':<20}{'stage':<11}{'mean':>7} {'p50':>7} {'p95':>7}")
    for name in paths:
        for stage, xs in times[name].items():
            print(f"{name:<20}{stage:<11}{_stats(xs)}")
        print(f"{'':<20}{'forwards':<11}{statistics.mean(forwards[name]):7.1f}")
    ratio = statistics.mean(times["generate (old)"]["total"]) / statistics.mean(
        times["speculative (new)"]["total"]
    )
    med = statistics.median(times["speculative (new)"]["total"]) * 1000
    print(
        f"speed-up old/new (mean per decision): {ratio:.2f}x; new median {med:.0f} ms "
        f"(target <= 200 ms)"
    )
    return 0 if same == n else 1


if __name__ == "__main__":
    raise SystemExit(main())
