"""An image-only Qwen2.5-VL processor that needs neither torchvision nor a video processor.

In transformers 5.x the stock ``Qwen2_5_VLProcessor`` always builds a video processor, and
``Qwen2VLVideoProcessor`` requires torchvision (which breaks the CPU torch build used here).
:class:`Qwen2_5_VLImageOnlyProcessor` (defined in the self-contained
:mod:`medvla_policy.model.processing_image_only`, which model folders ship as their processing
code) is the same processor with the video part left out: the tokenizer plus the numpy/PIL image
processor
(``Qwen2VLImageProcessorPil``). Importing this
module registers it with ``AutoProcessor`` (for ``Qwen2_5_VLConfig``), so
``AutoProcessor.from_pretrained`` resolves folders whose ``processor_config.json`` names it,
such as the tiny model from :func:`medvla_policy.model.tiny.make_tiny_vlm`.

:func:`load_processor` loads any folder: it tries ``AutoProcessor`` first and falls back to
the image-only processor for Qwen2-VL/Qwen2.5-VL checkpoints when torchvision is missing.

This module imports transformers at import time; import it lazily.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Final

from medvla_policy.model.stack import prepare
from medvla_safety.errors import MissingDependencyError

prepare()  # before torch loads triton (see medvla_policy.model.stack)

try:
    from transformers import AutoProcessor, InternVLConfig, Qwen2_5_VLConfig, Qwen3VLConfig
    from transformers.models.internvl.processing_internvl import InternVLProcessor
    from transformers.models.qwen3_vl.processing_qwen3_vl import Qwen3VLProcessor
    from transformers.processing_utils import ProcessorMixin

    from medvla_policy.model.processing_image_only import ImageOnly, Qwen2_5_VLImageOnlyProcessor
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise MissingDependencyError(
        "the Hugging Face proposer", "vlm", exc.name or "transformers"
    ) from exc

__all__ = [
    "IMAGE_ONLY_MODEL_TYPES",
    "InternVLImageOnlyProcessor",
    "Qwen2_5_VLImageOnlyProcessor",
    "Qwen3VLImageOnlyProcessor",
    "load_processor",
    "register",
]

#: Model types whose checkpoints the image-only processor can serve.
IMAGE_ONLY_MODEL_TYPES: Final = frozenset({"internvl", "qwen2_5_vl", "qwen2_vl", "qwen3_vl"})


class Qwen3VLImageOnlyProcessor(ImageOnly, Qwen3VLProcessor):  # type: ignore[misc, unused-ignore]
    """Qwen3-VL's processor for images and text only (no video, no torchvision).

    Example:
        >>> Qwen3VLImageOnlyProcessor.get_attributes()
        ['image_processor', 'tokenizer']
    """


class InternVLImageOnlyProcessor(ImageOnly, InternVLProcessor):  # type: ignore[misc, unused-ignore]
    """InternVL's processor for images and text only (no video, no torchvision).

    Its tokenizer must name InternVL's image tokens (``start_image_token``,
    ``end_image_token``, ``context_image_token``, ``video_token``).

    Args:
        image_processor: ``GotOcr2ImageProcessorPil`` (the numpy/PIL backend).
        tokenizer: The model's tokenizer.
        image_seq_length: Context tokens per tile (saved with the processor).
        chat_template: The Jinja chat template.

    Example:
        >>> InternVLImageOnlyProcessor.get_attributes()
        ['image_processor', 'tokenizer']
    """

    def __init__(
        self,
        image_processor: Any = None,
        tokenizer: Any = None,
        image_seq_length: int = 256,
        chat_template: str | None = None,
        **kwargs: Any,
    ) -> None:
        # named here so that save_pretrained records it (it saves the __init__ arguments)
        super().__init__(
            image_processor=image_processor,
            tokenizer=tokenizer,
            image_seq_length=image_seq_length,
            chat_template=chat_template,
            **kwargs,
        )


_IMAGE_ONLY: Final[dict[str, Any]] = {
    "internvl": InternVLImageOnlyProcessor,
    "qwen2_vl": Qwen2_5_VLImageOnlyProcessor,
    "qwen2_5_vl": Qwen2_5_VLImageOnlyProcessor,
    "qwen3_vl": Qwen3VLImageOnlyProcessor,
}


def register() -> None:
    """Register the image-only processors with ``AutoProcessor`` (idempotent).

    Each is registered for its config (``Qwen2_5_VLConfig``, ``Qwen3VLConfig``,
    ``InternVLConfig``): folders that name it in ``processor_config.json`` load it, and so
    do folders of those families that name no processor.
    """
    auto: Any = AutoProcessor
    auto.register(Qwen2_5_VLConfig, Qwen2_5_VLImageOnlyProcessor, exist_ok=True)
    auto.register(Qwen3VLConfig, Qwen3VLImageOnlyProcessor, exist_ok=True)
    auto.register(InternVLConfig, InternVLImageOnlyProcessor, exist_ok=True)


register()


def _read_json(path: Path) -> dict[str, Any]:
    try:
        with path.open(encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def load_processor(
    model_path: str | os.PathLike[str], *, image_only: bool | None = None
) -> ProcessorMixin:
    """Load the processor of a local model folder (never from a hub).

    Args:
        model_path: A folder with the tokenizer, processor and model configs.
        image_only: True forces the image-only processor; False forces ``AutoProcessor``;
            None (default) uses ``AutoProcessor`` and falls back to the image-only processor
            for Qwen2-VL/Qwen2.5-VL folders when the stock one cannot be built.

    Returns:
        A processor with a tokenizer and an image processor.

    Raises:
        ValueError: When the folder has no multimodal processor.
    """
    from medvla_policy.model.model_folder import check_model_folder

    path = check_model_folder(model_path)
    auto: Any = AutoProcessor
    model_type = _read_json(path / "config.json").get("model_type")
    image_only_class: Any = _IMAGE_ONLY.get(str(model_type), Qwen2_5_VLImageOnlyProcessor)
    named = _read_json(path / "processor_config.json").get("processor_class")
    if image_only is None and named in {c.__name__ for c in _IMAGE_ONLY.values()}:
        image_only = True
    if image_only:
        proc = image_only_class.from_pretrained(
            str(path), local_files_only=True, trust_remote_code=False
        )
    else:
        try:
            proc = auto.from_pretrained(str(path), local_files_only=True, trust_remote_code=False)
        except ImportError:
            if image_only is False or model_type not in IMAGE_ONLY_MODEL_TYPES:
                raise
            proc = image_only_class.from_pretrained(
                str(path), local_files_only=True, trust_remote_code=False
            )
    if not isinstance(proc, ProcessorMixin) or getattr(proc, "image_processor", None) is None:
        raise ValueError(
            f"{path} has no multimodal processor (got {type(proc).__name__}); a vision-language "
            "model folder needs processor/preprocessor configs next to the tokenizer"
        )
    return proc
