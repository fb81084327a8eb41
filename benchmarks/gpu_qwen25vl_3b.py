"""End-to-end decision latency of the Qwen2.5-VL-3B architecture on one GPU (random weights).

No download: the model is built from the public config of Qwen/Qwen2.5-VL-3B-Instruct (written
out below) with random bf16 weights directly on the GPU, and the tokenizer is trained here
on the project's prompts, padded with filler pieces to Qwen's vocabulary size (151,643 regular
tokens, special tokens at Qwen's ids) so the grammar mask has a realistic size. Each decision
is the real proposer path (medvla_policy.model.hf.HFVisionLanguageProposer): state-aware prompt, two
480x640 camera views, Qwen image preprocessing, generation under the ``state`` grammar,
decoding and the kernel parse.

Random weights fill the bounded think/answer texts, so decisions here are as long as the
grammar allows: the figure is an upper bound for the chosen bounds. Target: < 1 s.

Usage (about 1-2 minutes on an H100):
    python benchmarks/gpu_qwen25vl_3b.py [--decisions 8] [--think 64] [--answer 32]
    python benchmarks/gpu_qwen25vl_3b.py --smoke      # a 2-layer version on CPU, to test it

Without CUDA (and without --smoke) it says so and exits 0.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# config.json of Qwen/Qwen2.5-VL-3B-Instruct (public), as published on the hub.
QWEN25_VL_3B: dict[str, Any] = {
    "architectures": ["Qwen2_5_VLForConditionalGeneration"],
    "attention_dropout": 0.0,
    "bos_token_id": 151643,
    "eos_token_id": 151645,
    "vision_start_token_id": 151652,
    "vision_end_token_id": 151653,
    "vision_token_id": 151654,
    "image_token_id": 151655,
    "video_token_id": 151656,
    "hidden_act": "silu",
    "hidden_size": 2048,
    "initializer_range": 0.02,
    "intermediate_size": 11008,
    "max_position_embeddings": 128000,
    "max_window_layers": 70,
    "model_type": "qwen2_5_vl",
    "num_attention_heads": 16,
    "num_hidden_layers": 36,
    "num_key_value_heads": 2,
    "rms_norm_eps": 1e-06,
    "rope_theta": 1000000.0,
    "sliding_window": 32768,
    "tie_word_embeddings": True,
    "torch_dtype": "bfloat16",
    "use_cache": True,
    "use_sliding_window": False,
    "vision_config": {
        "depth": 32,
        "hidden_act": "silu",
        "hidden_size": 1280,
        "intermediate_size": 3420,
        "num_heads": 16,
        "in_chans": 3,
        "out_hidden_size": 2048,
        "patch_size": 14,
        "spatial_merge_size": 2,
        "spatial_patch_size": 14,
        "window_size": 112,
        "fullatt_block_indexes": [7, 15, 23, 31],
        "tokens_per_second": 2,
        "temporal_patch_size": 2,
    },
    "rope_scaling": {"type": "mrope", "mrope_section": [16, 24, 24]},
    "vocab_size": 151936,
}

# Qwen2.5's special tokens, in id order from 151643.
QWEN_SPECIALS = (
    "<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|object_ref_start|>", "<|object_ref_end|>",
    "<|box_start|>", "<|box_end|>", "<|quad_start|>", "<|quad_end|>", "<|vision_start|>",
    "<|vision_end|>", "<|vision_pad|>", "<|image_pad|>", "<|video_pad|>", "<tool_call>",
    "</tool_call>", "<|fim_prefix|>", "<|fim_middle|>", "<|fim_suffix|>", "<|fim_pad|>",
    "<|repo_name|>", "<|file_sep|>",
)  # fmt: skip


def _num(meta: Mapping[str, object], key: str) -> float:
    value = meta[key]
    assert isinstance(value, int | float), (key, value)
    return float(value)


def build_processor() -> tuple[Any, Any]:
    """The tokenizer (Qwen's vocabulary size, its special tokens at Qwen's ids) and processor."""
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    from medvla_policy.model.hf_processor import Qwen2_5_VLImageOnlyProcessor
    from medvla_policy.model.tiny import CHAT_TEMPLATE, build_tokenizer, corpus

    tokenizer = build_tokenizer(
        list(corpus(n=256)), vocab_size=8192, special_tokens=QWEN_SPECIALS, regular_size=151643
    )
    assert tokenizer.convert_tokens_to_ids("<|image_pad|>") == QWEN25_VL_3B["image_token_id"]
    assert tokenizer.convert_tokens_to_ids("<|im_end|>") == QWEN25_VL_3B["eos_token_id"]
    assert tokenizer.convert_tokens_to_ids("<|vision_start|>") == 151652
    processor = Qwen2_5_VLImageOnlyProcessor(
        image_processor=Qwen2VLImageProcessorPil(), tokenizer=tokenizer, chat_template=CHAT_TEMPLATE
    )
    return tokenizer, processor


def build_model(smoke: bool, device: str, dtype: Any) -> Any:
    """The Qwen2.5-VL-3B architecture with random weights (2 small layers with ``smoke``)."""
    import torch
    import transformers

    cfg = dict(QWEN25_VL_3B)
    if smoke:
        cfg.update(
            num_hidden_layers=2,
            hidden_size=256,
            intermediate_size=512,
            num_attention_heads=4,
            num_key_value_heads=2,
            rope_scaling={"type": "mrope", "mrope_section": [8, 12, 12]},
        )
        cfg["vision_config"] = dict(
            cfg["vision_config"],
            depth=2,
            hidden_size=128,
            intermediate_size=256,
            num_heads=2,
            out_hidden_size=256,
            fullatt_block_indexes=[1],
        )
    config = transformers.Qwen2_5_VLConfig.from_dict(cfg)
    torch.manual_seed(0)
    model_class: Any = transformers.Qwen2_5_VLForConditionalGeneration
    generation_config: Any = transformers.GenerationConfig
    with torch.device(device):
        model = model_class(config).to(dtype)
    model.generation_config = generation_config(
        eos_token_id=[151645, 151643], pad_token_id=151643, do_sample=False
    )
    return model


def observations() -> Callable[[int], Any]:
    """Decision ``i``'s input: four states in turn, two random 480x640 views."""
    import numpy as np

    from medvla_safety.runtime.loop import ProposerInput
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    base = spec.example_state()
    ready = dict(base, camera_ok=True, range_initialized=True, exposure=0.5, focus=0.8)
    states = [
        base,
        dict(ready, err_x_um=40.0, err_y_um=-12.0),
        dict(ready, err_x_um=1.0, err_y_um=-2.0),
        dict(ready, estop_latched=True),
    ]
    rng = np.random.default_rng(0)
    images = tuple(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(2))

    def obs(i: int) -> ProposerInput:
        return ProposerInput.for_state(
            states[i % len(states)],
            spec,
            observation_id=i,
            images=images,
            instruction="Insert the needle through the electrode hole.",
        )

    return obs


def time_decisions(
    common: dict[str, Any], obs: Callable[[int], Any], decisions: int, warmups: int
) -> dict[str, Any]:
    """Median latencies under the state grammar and unconstrained at the same token count."""
    from medvla_policy.model.hf import HFVisionLanguageProposer

    constrained = HFVisionLanguageProposer(constraint="state", **common)
    print(
        f"grammar: think <= {common['think_max_chars']}, answer <= "
        f"{common['answer_max_chars']} chars; rules compiled in "
        f"{constrained.grammar_warmup_s:.1f} s (once per tokenizer)"
    )
    oid = 0
    for _ in range(warmups * 4):  # warm-up: kernels, caches, grammars (every state)
        constrained.propose(obs(oid))
        oid += 1
    lat, gen, toks, ok = [], [], [], 0
    first = None
    for _ in range(decisions):
        o = obs(oid)
        r = constrained.propose(o)
        oid += 1
        first = first or r
        ok += r.function in o.allowed
        lat.append(_num(r.meta, "latency_s"))
        gen.append(_num(r.meta, "generate_s"))
        toks.append(int(_num(r.meta, "new_tokens")))
    assert first is not None
    n_tok = int(statistics.median(toks))
    free = HFVisionLanguageProposer(
        constraint="off", max_new_tokens=n_tok, min_new_tokens=n_tok, **common
    )
    free.propose(obs(oid))
    oid += 1
    lat_off = []
    for _ in range(decisions):
        r = free.propose(obs(oid))
        oid += 1
        lat_off.append(_num(r.meta, "latency_s"))
    constrained.close()
    free.close()
    return {
        "lat": lat,
        "gen": gen,
        "n_tok": n_tok,
        "ok": ok,
        "lat_off": lat_off,
        "prompt_tokens": int(_num(first.meta, "prompt_tokens")),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--decisions", type=int, default=8, help="timed decisions per mode")
    ap.add_argument("--think", type=int, default=64, help="think bound in characters")
    ap.add_argument("--answer", type=int, default=32, help="answer bound in characters")
    ap.add_argument("--smoke", action="store_true", help="2 layers on CPU, to test the script")
    args = ap.parse_args()

    try:
        import torch
    except ImportError:
        print("torch is not installed: pip install 'medvla-safety[vlm]'")
        return 0
    if not args.smoke and not torch.cuda.is_available():
        print("no CUDA device: this benchmark needs a GPU (use --smoke to test it on CPU)")
        return 0

    import transformers

    t_start = time.perf_counter()
    device = "cpu" if args.smoke else "cuda"
    dtype = torch.float32 if args.smoke else torch.bfloat16
    if device == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        print(
            f"device: {torch.cuda.get_device_name(0)}, torch {torch.__version__}, "
            f"transformers {transformers.__version__}"
        )
    tokenizer, processor = build_processor()
    t_tok = time.perf_counter()
    model = build_model(args.smoke, device, dtype)
    n_params = sum(p.numel() for p in model.parameters())
    t_model = time.perf_counter()
    print(
        f"model: Qwen2.5-VL-3B architecture{' (smoke: 2 layers)' if args.smoke else ''}, "
        f"{n_params / 1e9:.2f} B parameters, {dtype}, random weights, built in "
        f"{t_model - t_tok:.1f} s; tokenizer {len(tokenizer)} tokens in {t_tok - t_start:.1f} s"
    )
    common = {
        "model": model,
        "processor": processor,
        "device": device,
        "dtype": "float32" if args.smoke else "bfloat16",
        "think_max_chars": args.think,
        "answer_max_chars": args.answer,
    }
    m = time_decisions(common, observations(), args.decisions, 1 if args.smoke else 2)
    lat, n_tok = m["lat"], m["n_tok"]
    med, med_off = statistics.median(lat), statistics.median(m["lat_off"])
    p90 = sorted(lat)[max(0, int(0.9 * len(lat)) - 1)]
    print(f"prompt: {m['prompt_tokens']} tokens (two 480x640 views)")
    print(f"decisions (state grammar): {len(lat)}, allowed & well-formed: {m['ok']}/{len(lat)}")
    print(
        f"  latency median {med:.3f} s, p90 {p90:.3f} s, generate median "
        f"{statistics.median(m['gen']):.3f} s, new tokens median {n_tok}, "
        f"{1e3 * statistics.median(m['gen']) / max(1, n_tok):.1f} ms/token"
    )
    print(
        f"  unconstrained at the same token count: median {med_off:.3f} s -> grammar overhead "
        f"{100 * (med / med_off - 1):+.1f}%"
    )
    verdict = "meets" if med < 1.0 else "misses"
    print(
        f"target < 1 s per decision: {verdict} ({med:.3f} s); total run "
        f"{time.perf_counter() - t_start:.0f} s"
    )
    if device == "cuda":
        print(f"peak GPU memory: {torch.cuda.max_memory_allocated() / 2**30:.1f} GiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
