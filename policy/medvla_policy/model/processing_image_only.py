"""Qwen2.5-VL's processor for images and text only, as a self-contained module.

In transformers 5.x the stock ``Qwen2_5_VLProcessor`` always builds a video processor, and
``Qwen2VLVideoProcessor`` requires torchvision (which breaks the CPU torch build used here).
:class:`Qwen2_5_VLImageOnlyProcessor` is the same processor with the video part left out.

This file imports nothing but transformers, so :func:`medvla_policy.model.tiny.make_tiny_vlm` ships
it in the model folder as the model's own processing code (``auto_map`` in
``processor_config.json``): a standard server started with ``--trust-remote-code``
(``transformers serve``) then loads the folder as a vision-language model instead of falling
back to the bare tokenizer and dropping the images. Inside this project, import it through
:mod:`medvla_policy.model.hf_processor`, which registers it with ``AutoProcessor``.
"""

from __future__ import annotations

from typing import Any

# in this project: keep triton out first (see medvla_policy.model.stack); a server's copy skips it
try:
    from medvla_policy.model.stack import prepare
except ImportError:  # pragma: no cover - only in a model folder's copy of this file
    pass
else:
    prepare()

from transformers.models.qwen2_5_vl.processing_qwen2_5_vl import Qwen2_5_VLProcessor

__all__ = ["ImageOnly", "Qwen2_5_VLImageOnlyProcessor"]


class ImageOnly:
    """Mixin for a processor class that declares a video processor: build it without one.

    Put it before the stock processor class (``class X(ImageOnly, StockProcessor)``).
    """

    def __init__(
        self,
        image_processor: Any = None,
        tokenizer: Any = None,
        chat_template: str | None = None,
        **kwargs: Any,
    ) -> None:
        parent: Any = super().__init__
        parent(
            image_processor=image_processor,
            tokenizer=tokenizer,
            video_processor=None,
            chat_template=chat_template,
            **kwargs,
        )


class Qwen2_5_VLImageOnlyProcessor(ImageOnly, Qwen2_5_VLProcessor):  # type: ignore[misc, unused-ignore]
    """Qwen2.5-VL's processor for images and text only (no video, no torchvision).

    Args:
        image_processor: A Qwen2-VL image processor (the PIL backend works without torchvision).
        tokenizer: The model's tokenizer.
        chat_template: The Jinja chat template.

    Example:
        >>> Qwen2_5_VLImageOnlyProcessor.get_attributes()
        ['image_processor', 'tokenizer']
    """
