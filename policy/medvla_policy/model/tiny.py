"""A tiny, random-weight Qwen2.5-VL for tests and demos: the real loading path, no download.

:func:`make_tiny_vlm` writes a folder that ``from_pretrained`` loads like any checkpoint:

* a byte-level BPE tokenizer trained here with ``tokenizers`` on the prompts and triplets this
  project uses (so tags and function names are a few tokens each), with Qwen's special tokens;
* a Qwen2.5-VL with a few small layers and a small vision tower, random weights (seeded);
* the numpy/PIL image processor config and the image-only processor
  (:class:`medvla_policy.model.hf_processor.Qwen2_5_VLImageOnlyProcessor`) with a Qwen-style chat
  template that renders tools, the processor's source shipped beside them as the folder's own code
  (``auto_map``), so a standard server (``transformers serve --trust-remote-code``) loads the
  folder as a vision-language model.

Its outputs are noise, but under ``constraint="state"`` they are well-formed allowed calls.

Example:
    >>> path = make_tiny_vlm("/tmp/tiny-vlm", overwrite=True)  # doctest: +SKIP
    >>> sorted(p.name for p in path.iterdir())[:3]  # doctest: +SKIP
    ['chat_template.jinja', 'config.json', 'generation_config.json']
"""

from __future__ import annotations

import json
import os
import random
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Final

from medvla_policy.model.grammar import TripletBounds
from medvla_policy.model.stack import import_model_stack
from medvla_policy.prompt import PROMPT_VERSION, build_prompt
from medvla_safety.errors import MissingDependencyError
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec, load_spec
from medvla_safety.runtime.spec.domain import DomainSampler

__all__ = [
    "CHAT_TEMPLATE",
    "SPECIAL_TOKENS",
    "TINY_MARKER",
    "build_tokenizer",
    "corpus",
    "make_tiny_vlm",
    "tiny_config",
]

#: Qwen's special tokens, in id order (ids 0..6 of the tiny tokenizer).
SPECIAL_TOKENS: Final = (
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
)

#: A Qwen2.5-VL-style chat template: system/user/assistant/tool turns, one placeholder per
#: image, and tools as Qwen renders them (a ``# Tools`` system section with the signatures in
#: ``<tools>``, calls in ``<tool_call>``), so a server that passes tools to the template (as
#: ``transformers serve`` does) shows them to the model and its Qwen parser reads the calls.
CHAT_TEMPLATE: Final = (
    "{% macro render(content) %}"
    "{% if content is string %}{{ content }}"
    "{% elif content %}{% for part in content %}"
    "{% if part['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif part['type'] == 'text' %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}"
    "{% endmacro %}"
    "{% if tools %}"
    "<|im_start|>system\n"
    "{% if messages[0]['role'] == 'system' %}{{ render(messages[0]['content']) }}\n\n{% endif %}"
    "# Tools\n\nYou may call one or more functions to assist with the user query.\n\n"
    "You are provided with function signatures within <tools></tools> XML tags:\n<tools>"
    "{% for tool in tools %}{{ '\\n' }}"
    "{{ (tool['function'] if 'function' in tool else tool) | tojson }}"
    "{% endfor %}"
    "{{ '\\n' }}</tools>\n\nFor each function call, return a json object with function name and "
    "arguments within <tool_call></tool_call> XML tags:\n<tool_call>\n"
    '{"name": <function-name>, "arguments": <args-json-object>}\n</tool_call><|im_end|>\n'
    "{% endif %}"
    "{% for message in messages %}"
    "{% if message['role'] == 'system' and tools and loop.first %}"
    "{% elif message['role'] == 'tool' %}"
    "<|im_start|>user\n<tool_response>\n{{ render(message['content']) }}\n</tool_response>"
    "<|im_end|>\n"
    "{% else %}"
    "<|im_start|>{{ message['role'] }}\n{{ render(message['content']) }}"
    "{% for call in message.get('tool_calls') or [] %}"
    "{% set fn = call['function'] if 'function' in call else call %}"
    '{{ "\\n" }}<tool_call>\n{"name": {{ fn["name"] | tojson }}, "arguments": '
    "{{ fn['arguments'] | tojson }}}\n</tool_call>"
    "{% endfor %}"
    "<|im_end|>\n"
    "{% endif %}"
    "{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

#: The provenance file written next to the weights.
TINY_MARKER: Final = "medvla_tiny_vlm.json"

_QWEN_SPLIT: Final = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*"
    r"|\s*[\r\n]+|\s+(?!\S)|\s+"
)


def _import_stack() -> tuple[Any, Any, Any]:
    torch, transformers = import_model_stack("make_tiny_vlm")
    try:
        import tokenizers
    except ImportError as exc:
        raise MissingDependencyError("make_tiny_vlm", "vlm", exc.name or "tokenizers") from exc
    return torch, transformers, tokenizers


def corpus(
    spec: Spec | str = "electrode-implantation-v1", *, n: int = 64, seed: int = 0
) -> Iterator[str]:
    """Text the tiny tokenizer is trained on: prompts, triplets, names and tags.

    Example:
        >>> any("<function>INSERT</function>" in t for t in corpus(n=4))
        True
    """
    from medvla_policy.scripted import decide

    spec = load_spec(spec)
    rng = random.Random(seed)
    # Mostly small magnitudes, as in the task, with the odd value from the range.
    sample = DomainSampler(spec, rng, p_true=0.7, small=30.0, p_small=0.8, digits=3)
    instructions = spec.task.instructions
    for i in range(n):
        state = {**spec.example_state(), **sample()}
        obs = ProposerInput.for_state(
            state,
            spec,
            observation_id=i,
            images=("frame", "frame"),  # placeholders: the prompt only counts them
            instruction=rng.choice(instructions),
        )
        prompt = build_prompt(obs, spec=spec)
        if i == 0:
            yield prompt.system
        yield prompt.user
        d = decide(obs, spec)
        yield format_triplet(d.function, d.think, d.answer)
    for name in spec.function_names:
        yield format_triplet(name, "", "")
        yield f"{name} {name.lower()} {name.replace('_', ' ')}"
    yield "".join(chr(c) for c in range(32, 127))


def _filler_tokens(count: int, taken: set[str], seed: int) -> list[str]:
    """Distinct byte-level pieces that look like BPE tokens (for a realistic vocabulary size)."""
    from tokenizers import pre_tokenizers

    rng = random.Random(seed)
    space = "\u0120"  # the byte-level spelling of a leading space
    lower = "abcdefghijklmnopqrstuvwxyz"
    other = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.,;:()[]{}=+-*/"
    alphabet = sorted(pre_tokenizers.ByteLevel.alphabet())
    out: list[str] = []
    seen = set(taken)
    while len(out) < count:
        n = rng.randint(2, 9)
        r = rng.random()
        if r < 0.85:
            body = "".join(rng.choice(lower if rng.random() < 0.85 else other) for _ in range(n))
        else:
            body = "".join(rng.choice(alphabet) for _ in range(n))
        piece = (space + body) if rng.random() < 0.45 else body
        if piece not in seen:
            seen.add(piece)
            out.append(piece)
    return out


def build_tokenizer(
    texts: Iterator[str] | list[str],
    *,
    vocab_size: int = 1024,
    special_tokens: tuple[str, ...] = SPECIAL_TOKENS,
    regular_size: int | None = None,
    seed: int = 0,
    named_tokens: Mapping[str, str] | None = None,
) -> Any:
    """Train a byte-level BPE tokenizer (Qwen's pre-tokenizer) and wrap it for transformers.

    Args:
        texts: The training corpus.
        vocab_size: Target size of the trained vocabulary.
        special_tokens: Special tokens; ``<|im_end|>`` and ``<|endoftext|>`` must be among them.
        regular_size: When given, pad the regular vocabulary with distinct filler pieces up to
            this many tokens (merges never produce them, but a grammar mask must consider them,
            as with a real 150k vocabulary) and put the special tokens after them, so they get
            ids ``regular_size``, ``regular_size + 1``, … (Qwen's start at 151643).
        seed: Seeds the filler pieces.
        named_tokens: Model-specific named special tokens (``{"start_image_token": "<img>"}``):
            each becomes a tokenizer attribute (and ``…_id``) that survives ``save_pretrained``,
            as InternVL's processor needs. Each must be among ``special_tokens``.

    Returns:
        A ``transformers`` fast tokenizer: special tokens at ids 0.. (or after the padding),
        ``<|im_end|>`` as end of sequence and ``<|endoftext|>`` as padding.
    """
    _, transformers, tokenizers = _import_stack()
    from tokenizers import decoders, models, normalizers, pre_tokenizers, trainers

    def pipeline(tok: Any) -> Any:
        tok.normalizer = normalizers.NFC()
        tok.pre_tokenizer = pre_tokenizers.Sequence(
            [
                pre_tokenizers.Split(tokenizers.Regex(_QWEN_SPLIT), behavior="isolated"),
                pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
            ]
        )
        tok.decoder = decoders.ByteLevel()
        return tok

    tok = pipeline(tokenizers.Tokenizer(models.BPE()))
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=2,
        special_tokens=[] if regular_size is not None else list(special_tokens),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(list(texts), trainer)
    if regular_size is not None:
        model = json.loads(tok.to_str())["model"]
        vocab: dict[str, int] = dict(model["vocab"])
        merges: list[tuple[str, str]] = []
        for m in model["merges"]:
            a, b = m.split(" ", 1) if isinstance(m, str) else m
            merges.append((str(a), str(b)))
        if regular_size < len(vocab):
            raise ValueError(f"regular_size {regular_size} is below the trained {len(vocab)}")
        for piece in _filler_tokens(regular_size - len(vocab), set(vocab), seed):
            vocab[piece] = len(vocab)
        tok = pipeline(tokenizers.Tokenizer(models.BPE(vocab=vocab, merges=merges)))
        tok.add_special_tokens(list(special_tokens))
    return transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        unk_token=None,
        model_max_length=32768,
        extra_special_tokens=dict(named_tokens) if named_tokens else None,
    )


def tiny_config(tokenizer: Any, **overrides: Any) -> Any:
    """A tiny ``Qwen2_5_VLConfig`` whose special-token ids match ``tokenizer``.

    Args:
        tokenizer: The tiny tokenizer (its size, rounded up to 64, is the vocabulary).
        **overrides: ``text`` and ``vision`` dicts update the sub-configs.
    """
    _, transformers, _ = _import_stack()
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    vocab = (len(tokenizer) + 63) // 64 * 64
    text: dict[str, Any] = {
        "vocab_size": vocab,
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "max_position_embeddings": 4096,
        "rms_norm_eps": 1e-6,
        "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": [2, 3, 3]},
        "bos_token_id": ids["<|endoftext|>"],
        "eos_token_id": ids["<|im_end|>"],
        "pad_token_id": ids["<|endoftext|>"],
    }
    vision: dict[str, Any] = {
        "depth": 2,
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_heads": 2,
        "out_hidden_size": 64,
        "patch_size": 14,
        "spatial_merge_size": 2,
        "temporal_patch_size": 2,
        "window_size": 56,
        "fullatt_block_indexes": [1],
    }
    text.update(overrides.pop("text", {}))
    vision.update(overrides.pop("vision", {}))
    return transformers.Qwen2_5_VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        **overrides,
    )


def _ship_processing_code(path: Path, source: str, processor_class: type) -> None:
    """Ship the processor as the folder's own code (``auto_map``).

    The standard way a folder tells a loader that knows nothing of this project
    (``AutoProcessor`` with ``trust_remote_code``, as ``transformers serve
    --trust-remote-code`` loads it) which processor it needs; without it such a loader falls
    back to the bare tokenizer and drops the images.
    """
    module = Path(source).stem
    shutil.copyfile(source, path / f"{module}.py")
    config_file = path / "processor_config.json"
    config = json.loads(config_file.read_text(encoding="utf-8"))
    config["auto_map"] = {"AutoProcessor": f"{module}.{processor_class.__name__}"}
    config_file.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def make_tiny_vlm(
    directory: str | os.PathLike[str],
    *,
    seed: int = 0,
    vocab_size: int = 1024,
    max_pixels: int = 112 * 112,
    overwrite: bool = False,
) -> Path:
    """Build and save a tiny random-weight Qwen2.5-VL with a locally trained tokenizer.

    Args:
        directory: Where to write it (created; must be empty unless ``overwrite``).
        seed: Seeds the weights (and the corpus the tokenizer is trained on).
        vocab_size: Target vocabulary of the tokenizer.
        max_pixels: Largest image area after resizing (keeps image tokens few).
        overwrite: Replace an existing folder.

    Returns:
        The folder, ready for ``HFVisionLanguageProposer(model_path=...)``.

    Raises:
        FileExistsError: When ``directory`` is not empty and ``overwrite`` is false.
        MissingDependencyError: Without the ``vlm`` extra.
    """
    torch, transformers, _ = _import_stack()
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    from medvla_policy.model import processing_image_only
    from medvla_policy.model.hf_processor import Qwen2_5_VLImageOnlyProcessor

    path = Path(directory)
    if path.exists() and any(path.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{path} is not empty; pass overwrite=True to replace it")
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)

    tokenizer = build_tokenizer(list(corpus(seed=seed)), vocab_size=vocab_size)
    config = tiny_config(tokenizer)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = transformers.Qwen2_5_VLForConditionalGeneration(config)
    stop = [
        tokenizer.convert_tokens_to_ids("<|im_end|>"),
        tokenizer.convert_tokens_to_ids("<|endoftext|>"),
    ]
    model.generation_config = transformers.GenerationConfig(
        eos_token_id=stop, pad_token_id=stop[1], do_sample=False
    )
    image_processor = Qwen2VLImageProcessorPil(
        size={"shortest_edge": 28 * 28, "longest_edge": max_pixels}
    )
    processor = Qwen2_5_VLImageOnlyProcessor(
        image_processor=image_processor, tokenizer=tokenizer, chat_template=CHAT_TEMPLATE
    )
    model.save_pretrained(path)
    processor.save_pretrained(path)
    image_processor.save_pretrained(path)  # preprocessor_config.json, for tools that want it
    _ship_processing_code(path, processing_image_only.__file__, Qwen2_5_VLImageOnlyProcessor)
    marker = {
        "kind": "tiny random-weight Qwen2.5-VL (not a trained model)",
        "seed": seed,
        "tokenizer_vocab": len(tokenizer),
        "model_vocab": config.text_config.vocab_size,
        "parameters": sum(p.numel() for p in model.parameters()),
        "prompt_version": PROMPT_VERSION,
        "default_bounds": [TripletBounds().think_max_chars, TripletBounds().answer_max_chars],
        "transformers": transformers.__version__,
        "torch": torch.__version__,
    }
    (path / TINY_MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
    return path
