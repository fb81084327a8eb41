"""Vision-language backbones built from a config with random weights (no hub).

Each backbone is native in transformers 5: a tokenizer trained here
(:func:`medvla_policy.model.tiny. build_tokenizer`, Qwen's special tokens plus the backbone's image
tokens), a Qwen-style chat
template whose image placeholder is the backbone's own, a numpy/PIL image processor (never the
torchvision backend) and the model class ``AutoModelForImageTextToText`` resolves, so a saved
folder loads with ``from_pretrained`` like any checkpoint and the Hugging Face proposer
(``vlm-v1``) serves it.

Sizes (parameters with a 2,048-token vocabulary):

* ``1m``: text 128 × 4 layers, vision 64 × 2;
* ``5m``: text 256 × 4 layers, vision 128 × 4.

This module imports transformers when a backbone is built, not when it is imported.

Example:
    >>> sorted(BACKBONES)
    ['idefics3', 'internvl', 'mllama', 'paligemma', 'qwen2.5-vl', 'qwen3-vl']
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Final

from medvla_policy.model.tiny import SPECIAL_TOKENS, build_tokenizer

__all__ = ["BACKBONES", "SIZES", "Backbone", "Built", "build_backbone", "chat_template"]


@dataclass(frozen=True)
class _Size:
    text_hidden: int
    text_layers: int
    text_heads: int
    vision_hidden: int
    vision_layers: int
    vision_heads: int


#: The sizes ``--size`` takes.
SIZES: Final = {
    "1m": _Size(128, 4, 4, 64, 2, 2),
    "5m": _Size(256, 4, 4, 128, 4, 4),
}


def chat_template(image: str) -> str:
    """A Qwen-style chat template whose image placeholder is ``image``.

    Example:
        >>> "<|image|>" in chat_template("<|image|>")
        True
    """
    return (
        "{% for message in messages %}"
        "<|im_start|>{{ message['role'] }}\n"
        "{% if message['content'] is string %}{{ message['content'] }}"
        "{% else %}{% for part in message['content'] %}"
        "{% if part['type'] == 'image' %}" + image + "{% elif part['type'] == 'text' %}"
        "{{ part['text'] }}{% endif %}"
        "{% endfor %}{% endif %}<|im_end|>\n"
        "{% endfor %}"
        "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
    )


@dataclass(frozen=True)
class Built:
    """A freshly built backbone: the model (random weights) and its processor."""

    model: Any
    processor: Any


@dataclass(frozen=True)
class Backbone:
    """How to build one backbone family.

    Attributes:
        name: The ``--backbone`` name.
        model_type: ``config.model_type`` of the built model.
        extra_tokens: Special tokens the backbone needs besides Qwen's.
        bos: A beginning-of-sequence token the processor needs (added to ``extra_tokens``).
        build: ``build(tokenizer, size, image_px) -> Built`` (Qwen2.5-VL also takes
            ``patch=``, the patch side in pixels).
        named_tokens: Named special tokens the processor reads off the tokenizer
            (``(attribute, token)``; each token must be in ``extra_tokens``).
    """

    name: str
    model_type: str
    extra_tokens: tuple[str, ...]
    bos: str | None
    build: Callable[..., Built]
    named_tokens: tuple[tuple[str, str], ...] = ()


def _ids(tokenizer: Any, *tokens: str) -> list[int]:
    return [int(tokenizer.convert_tokens_to_ids(t)) for t in tokens]


def _vocab(tokenizer: Any) -> int:
    return (len(tokenizer) + 63) // 64 * 64


def _mrope(head_dim: int) -> list[int]:
    half = head_dim // 2
    a = half // 4
    b = (half - a) // 2
    return [a, b, half - a - b]


def _text(tokenizer: Any, s: _Size) -> dict[str, Any]:
    pad, eos = _ids(tokenizer, "<|endoftext|>", "<|im_end|>")
    return {
        "vocab_size": _vocab(tokenizer),
        "hidden_size": s.text_hidden,
        "intermediate_size": 2 * s.text_hidden,
        "num_hidden_layers": s.text_layers,
        "num_attention_heads": s.text_heads,
        "num_key_value_heads": max(1, s.text_heads // 2),
        "max_position_embeddings": 4096,
        "rms_norm_eps": 1e-6,
        "bos_token_id": pad,
        "eos_token_id": eos,
        "pad_token_id": pad,
        "tie_word_embeddings": True,
    }


def _generation_config(transformers: Any, tokenizer: Any) -> Any:
    eos, pad = _ids(tokenizer, "<|im_end|>", "<|endoftext|>")
    return transformers.GenerationConfig(eos_token_id=[eos, pad], pad_token_id=pad, do_sample=False)


def _qwen_image_processor(image_px: int, patch: int) -> Any:
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    unit = patch * 2
    side = max(unit, image_px // unit * unit)
    return Qwen2VLImageProcessorPil(
        size={"shortest_edge": unit * unit, "longest_edge": side * side},
        patch_size=patch,
        merge_size=2,
    )


def _qwen(
    tokenizer: Any,
    s: _Size,
    image_px: int,
    *,
    family: str,
    rope: dict[str, Any],
    text: dict[str, Any],
    vision: dict[str, Any],
) -> Built:
    """A Qwen-family VLM (``family``: ``qwen2_5_vl`` or ``qwen3_vl``) and its processor."""
    import transformers

    from medvla_policy.model import hf_processor

    classes: dict[str, tuple[Any, Any, Any]] = {
        "qwen2_5_vl": (
            transformers.Qwen2_5_VLConfig,
            transformers.Qwen2_5_VLForConditionalGeneration,
            hf_processor.Qwen2_5_VLImageOnlyProcessor,
        ),
        "qwen3_vl": (
            transformers.Qwen3VLConfig,
            transformers.Qwen3VLForConditionalGeneration,
            hf_processor.Qwen3VLImageOnlyProcessor,
        ),
    }
    config_class, model_class, processor_class = classes[family]
    text_config = {**_text(tokenizer, s), **text}
    head_dim = s.text_hidden // s.text_heads
    text_config["rope_parameters"] = {"rope_type": "default", "mrope_section": _mrope(head_dim)}
    text_config["rope_parameters"].update(rope)
    image, video, start, end = _ids(
        tokenizer, "<|image_pad|>", "<|video_pad|>", "<|vision_start|>", "<|vision_end|>"
    )
    config = config_class(
        text_config=text_config,
        vision_config={
            "depth": s.vision_layers,
            "hidden_size": s.vision_hidden,
            "intermediate_size": 2 * s.vision_hidden,
            "num_heads": s.vision_heads,
            "out_hidden_size": s.text_hidden,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            **vision,
        },
        image_token_id=image,
        video_token_id=video,
        vision_start_token_id=start,
        vision_end_token_id=end,
        tie_word_embeddings=True,
    )
    processor = processor_class(
        image_processor=_qwen_image_processor(image_px, int(vision["patch_size"])),
        tokenizer=tokenizer,
        chat_template=chat_template("<|vision_start|><|image_pad|><|vision_end|>"),
    )
    return Built(model_class(config), processor)


def _build_qwen25(tokenizer: Any, s: _Size, image_px: int, patch: int = 14) -> Built:
    return _qwen(
        tokenizer,
        s,
        image_px,
        family="qwen2_5_vl",
        rope={"rope_theta": 1e6},
        text={},
        vision={
            "patch_size": patch,
            "window_size": 4 * patch,  # windows of 2 x 2 merged cells (56 px at patch 14)
            "fullatt_block_indexes": [s.vision_layers - 1],
        },
    )


def _build_qwen3(tokenizer: Any, s: _Size, image_px: int) -> Built:
    return _qwen(
        tokenizer,
        s,
        image_px,
        family="qwen3_vl",
        rope={"rope_theta": 5e6, "mrope_interleaved": True},
        text={"head_dim": s.text_hidden // s.text_heads},
        vision={
            "patch_size": 16,
            "num_position_embeddings": 64,
            "deepstack_visual_indexes": [s.vision_layers - 1],
        },
    )


def _build_mllama(tokenizer: Any, s: _Size, image_px: int) -> Built:
    import transformers as tf

    transformers: Any = tf
    from transformers.models.mllama.image_processing_pil_mllama import MllamaImageProcessorPil

    text = _text(tokenizer, s)
    text.update(
        rope_parameters={"rope_type": "default", "rope_theta": 5e5},
        cross_attention_layers=[s.text_layers - 1],
    )
    tile = max(28, image_px // 14 * 14)
    (image,) = _ids(tokenizer, "<|image|>")
    config = transformers.MllamaConfig(
        text_config=text,
        vision_config={
            "hidden_size": s.vision_hidden,
            "intermediate_size": 2 * s.vision_hidden,
            "num_hidden_layers": s.vision_layers,
            "num_global_layers": 1,
            "attention_heads": s.vision_heads,
            "vision_output_dim": 2 * s.vision_hidden,
            "intermediate_layers_indices": [0],
            "image_size": tile,
            "patch_size": 14,
            "max_num_tiles": 1,
            "supported_aspect_ratios": [[1, 1]],
        },
        image_token_index=image,
    )
    model = transformers.MllamaForConditionalGeneration(config)
    image_processor = MllamaImageProcessorPil(
        size={"height": tile, "width": tile}, max_image_tiles=1
    )
    processor = transformers.MllamaProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        chat_template=chat_template("<|image|>"),
    )
    return Built(model, processor)


def _build_paligemma(tokenizer: Any, s: _Size, image_px: int) -> Built:
    import transformers as tf

    transformers: Any = tf
    from transformers.models.siglip.image_processing_pil_siglip import SiglipImageProcessorPil

    side = max(32, image_px // 16 * 16)
    tokens = (side // 16) ** 2
    text = _text(tokenizer, s)
    text.update(head_dim=s.text_hidden // s.text_heads, hidden_activation="gelu_pytorch_tanh")
    (image,) = _ids(tokenizer, "<image>")
    config = transformers.PaliGemmaConfig(
        text_config={"model_type": "gemma", **text},
        vision_config={
            "hidden_size": s.vision_hidden,
            "intermediate_size": 2 * s.vision_hidden,
            "num_hidden_layers": s.vision_layers,
            "num_attention_heads": s.vision_heads,
            "image_size": side,
            "patch_size": 16,
            "projection_dim": s.text_hidden,
            "vision_use_head": False,
        },
        image_token_index=image,
        projection_dim=s.text_hidden,
        hidden_size=s.text_hidden,
    )
    text_config: Any = config.text_config
    text_config.num_image_tokens = tokens
    model = transformers.PaliGemmaForConditionalGeneration(config)
    image_processor: Any = SiglipImageProcessorPil(size={"height": side, "width": side})
    image_processor.image_seq_length = tokens
    processor = transformers.PaliGemmaProcessor(
        image_processor=image_processor, tokenizer=tokenizer, chat_template=chat_template("<image>")
    )
    return Built(model, processor)


def _square_side(image_px: int, patch: int, merge: int) -> int:
    """The view side: at most ``image_px``, in whole cells of ``merge`` × ``merge`` patches.

    So the pixel shuffle divides the patch grid; never less than one cell.
    """
    cell = patch * merge
    return max(cell, image_px // cell * cell)


def _vit(s: _Size, side: int, patch: int) -> dict[str, Any]:
    """A plain ViT vision config (InternViT, Idefics3's SigLIP-style tower)."""
    return {
        "hidden_size": s.vision_hidden,
        "intermediate_size": 2 * s.vision_hidden,
        "num_hidden_layers": s.vision_layers,
        "num_attention_heads": s.vision_heads,
        "image_size": side,
        "patch_size": patch,
    }


def _shuffled(
    tokenizer: Any, s: _Size, image_px: int, patch: int, merge: int, image_token: str
) -> tuple[int, int, int, dict[str, Any]]:
    """Geometry of a ViT whose patches are pixel-shuffled ``merge`` × ``merge`` into one token.

    Returns the view side, the image tokens per view, the image token's id and the text
    config to complete.
    """
    side = _square_side(image_px, patch, merge)
    (image,) = _ids(tokenizer, image_token)
    return side, (side // patch) ** 2 // merge**2, image, _text(tokenizer, s)


def _assemble(
    model: Any,
    processor_class: Any,
    image_processor: Any,
    tokenizer: Any,
    placeholder: str,
    **processor_kwargs: Any,
) -> Built:
    """The model and its processor, whose chat template shows each view as ``placeholder``."""
    processor = processor_class(
        image_processor=image_processor,
        tokenizer=tokenizer,
        chat_template=chat_template(placeholder),
        **processor_kwargs,
    )
    return Built(model, processor)


def _build_internvl(tokenizer: Any, s: _Size, image_px: int) -> Built:
    """InternVL (InternViT + Qwen2 text, pixel-shuffle projector), one tile per view."""
    import transformers as tf

    transformers: Any = tf
    from transformers.models.got_ocr2.image_processing_pil_got_ocr2 import (
        GotOcr2ImageProcessorPil,
    )

    from medvla_policy.model.hf_processor import InternVLImageOnlyProcessor

    patch = 14  # the 0.5 pixel shuffle merges 2 x 2 patches
    side, tokens, image, text = _shuffled(tokenizer, s, image_px, patch, 2, "<IMG_CONTEXT>")
    text.update(model_type="qwen2", rope_parameters={"rope_type": "default", "rope_theta": 1e6})
    config = transformers.InternVLConfig(
        text_config=text,
        vision_config=_vit(s, side, patch),
        image_token_id=image,
        image_seq_length=tokens,
        downsample_ratio=0.5,
        tie_word_embeddings=True,
    )
    image_processor = GotOcr2ImageProcessorPil(
        size={"height": side, "width": side}, crop_to_patches=False, max_patches=1
    )
    return _assemble(
        transformers.InternVLForConditionalGeneration(config),
        InternVLImageOnlyProcessor,
        image_processor,
        tokenizer,
        "<IMG_CONTEXT>",
        image_seq_length=tokens,
    )


def _build_idefics3(tokenizer: Any, s: _Size, image_px: int) -> Built:
    """Idefics3 (SmolVLM's architecture: SigLIP-style vision + Llama text), no image splitting."""
    import transformers as tf

    transformers: Any = tf
    from transformers.models.idefics3.image_processing_pil_idefics3 import (
        Idefics3ImageProcessorPil,
    )

    patch, scale = 14, 2
    side, tokens, image, text = _shuffled(tokenizer, s, image_px, patch, scale, "<image>")
    text.update(model_type="llama", rope_parameters={"rope_type": "default", "rope_theta": 1e5})
    config = transformers.Idefics3Config(
        text_config=text,
        vision_config=_vit(s, side, patch),
        image_token_id=image,
        scale_factor=scale,
        tie_word_embeddings=True,
    )
    image_processor = Idefics3ImageProcessorPil(
        size={"longest_edge": side},
        max_image_size={"longest_edge": side},
        do_image_splitting=False,
    )
    return _assemble(
        transformers.Idefics3ForConditionalGeneration(config),
        transformers.Idefics3Processor,
        image_processor,
        tokenizer,
        "<image>",
        image_seq_len=tokens,
    )


_INTERNVL_TOKENS: Final = (
    ("start_image_token", "<img>"),
    ("end_image_token", "</img>"),
    ("context_image_token", "<IMG_CONTEXT>"),
    ("video_token", "<video>"),
)

#: The backbones ``--backbone`` takes.
BACKBONES: Final = {
    b.name: b
    for b in (
        Backbone("qwen2.5-vl", "qwen2_5_vl", (), None, _build_qwen25),
        Backbone("qwen3-vl", "qwen3_vl", (), None, _build_qwen3),
        Backbone(
            "mllama",
            "mllama",
            ("<|image|>", "<|python_tag|>", "<|begin_of_text|>"),
            "<|begin_of_text|>",
            _build_mllama,
        ),
        Backbone("paligemma", "paligemma", ("<image>", "<bos>"), "<bos>", _build_paligemma),
        Backbone(
            "internvl",
            "internvl",
            tuple(t for _, t in _INTERNVL_TOKENS),
            None,
            _build_internvl,
            _INTERNVL_TOKENS,
        ),
        Backbone(
            "idefics3",
            "idefics3",
            ("<fake_token_around_image>", "<image>", "<global-img>", "<end_of_utterance>"),
            None,
            _build_idefics3,
        ),
    )
}


def build_backbone(
    name: str,
    size: str,
    texts: Iterable[str],
    *,
    image_px: int = 56,
    vocab_size: int = 2048,
    seed: int = 0,
    patch_px: int | None = None,
) -> Built:
    """Build a random-weight backbone with a tokenizer trained on ``texts``.

    Args:
        name: One of :data:`BACKBONES`.
        size: One of :data:`SIZES`.
        texts: The corpus the tokenizer learns (prompts and completions).
        image_px: Side of each view after the image processor's resize.
        vocab_size: Target size of the trained vocabulary.
        seed: Seeds the weights.
        patch_px: The vision patch side in pixels (Qwen2.5-VL only; default 14). Smaller
            patches see finer detail at more vision tokens per view (8 px: ~3x at 112 px).

    Raises:
        ValueError: For an unknown backbone or size, or ``patch_px`` on another backbone.
    """
    if name not in BACKBONES:
        raise ValueError(f"unknown backbone {name!r}; use one of {', '.join(sorted(BACKBONES))}")
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r}; use one of {', '.join(SIZES)}")
    import torch
    import transformers

    spec = BACKBONES[name]
    options: dict[str, Any] = {}
    if patch_px is not None:
        if name != "qwen2.5-vl":
            raise ValueError(f"--patch-px is supported for qwen2.5-vl only, not {name}")
        if not 4 <= patch_px <= 32 or patch_px % 2:
            raise ValueError(f"--patch-px must be an even number in 4..32, not {patch_px}")
        options["patch"] = patch_px
    tokenizer = build_tokenizer(
        list(texts),
        vocab_size=vocab_size,
        special_tokens=(*SPECIAL_TOKENS, *spec.extra_tokens),
        named_tokens=dict(spec.named_tokens),
    )
    if spec.bos is not None:
        tokenizer.bos_token = spec.bos
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        built = spec.build(tokenizer, SIZES[size], image_px, **options)
    built.model.generation_config = _generation_config(transformers, tokenizer)
    return built
