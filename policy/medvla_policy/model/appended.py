"""Text tokens appended after a prompt's model inputs: a training completion, a forced opening.

Training appends the completion's tokens (tokenized on its own) to the processor's prompt
inputs (:func:`medvla_policy.train.encode.encode_row`); the ``vlm`` proposer appends the
reader's forced readout opening (:func:`medvla_policy.model.roi_reading.readout_prefix`) the
same way (:func:`opening_inputs`), so a served opening is the very tokens the trained
completion starts with. torch loads when a function is called.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Final

__all__ = ["PER_TOKEN", "append_tokens", "opening_inputs", "text_tokens"]

#: Per-token inputs some processors return beside input_ids, and their value on appended
#: tokens (None: repeat the last prompt position, e.g. Mllama's cross-attention mask).
PER_TOKEN: Final[dict[str, int | None]] = {
    "attention_mask": 1,
    "token_type_ids": 1,  # PaliGemma: 0 on the prefix, 1 on the suffix
    "mm_token_type_ids": 0,  # Qwen3-VL: 0 for text tokens
    "cross_attention_mask": None,
}


def text_tokens(tokenizer: Any, text: str) -> list[int]:
    """``text``'s token ids on its own (no special tokens added), as training tokenizes it."""
    return [int(t) for t in tokenizer(text, add_special_tokens=False)["input_ids"]]


def append_tokens(inputs: Mapping[str, Any], ids: Sequence[int]) -> dict[str, Any]:
    """``inputs`` (batch 1) with ``ids`` appended to ``input_ids`` and the per-token inputs."""
    import torch

    value = inputs["input_ids"]
    new = torch.tensor([list(ids)], dtype=value.dtype, device=value.device)
    out: dict[str, Any] = {}
    for key, value in inputs.items():
        if key == "input_ids":
            out[key] = torch.cat([value, new], dim=1)
        elif key in PER_TOKEN and isinstance(value, torch.Tensor):
            fill = PER_TOKEN[key]
            shape = (value.shape[0], len(ids), *value.shape[2:])
            if fill is None:
                extra = value[:, -1:].expand(shape)
            else:
                extra = torch.full(shape, fill, dtype=value.dtype, device=value.device)
            out[key] = torch.cat([value, extra], dim=1)
        else:
            out[key] = value
    return out


def opening_inputs(
    inputs: Mapping[str, Any], tokenizer: Any, opening: str | None
) -> tuple[Any, list[int]]:
    """The prompt inputs with a forced reply ``opening`` appended, and the opening's ids.

    ``opening`` None (or empty) leaves ``inputs`` as they are.
    """
    if not opening:
        return inputs, []
    ids = text_tokens(tokenizer, opening)
    return append_tokens(inputs, ids), ids
