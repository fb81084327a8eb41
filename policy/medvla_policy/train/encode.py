"""From ``datagen`` rows to model inputs with the loss on the response only.

A row's prompt is built exactly as the Hugging Face proposer builds it at serving time
(:func:`medvla_policy.prompt.hf_messages` through the processor's chat template, with both views);
the completion (the row's ``target``, or the triplet without reasoning for ``--no-cot``) is
tokenized on its own and appended, followed by the end-of-turn token. Labels are ``-100`` on
the prompt and on padding. Batches are right-padded to a multiple of 64 tokens (every new
length builds new CPU kernels).

Example:
    >>> completion({"target": "<think>t</think><answer>a</answer><function>E_STOP</function>",
    ...             "answer": "a", "function": "E_STOP"}, cot=False)
    '<think></think><answer>a</answer><function>E_STOP</function>'
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Final

from medvla_policy.model.appended import PER_TOKEN as _PER_TOKEN
from medvla_policy.model.appended import append_tokens, text_tokens
from medvla_policy.prompt import Prompt, hf_messages
from medvla_safety.runtime.gate.proposal import format_triplet

__all__ = [
    "END_OF_TURN",
    "PAD_MULTIPLE",
    "Collator",
    "completion",
    "encode_row",
    "prompt_text",
    "sft_dataset",
    "sft_example",
]

#: Sequence lengths are padded up to a multiple of this.
PAD_MULTIPLE: Final = 64
#: The token that ends the assistant turn (the proposer stops on it).
END_OF_TURN: Final = "<|im_end|>"
_IGNORE: Final = -100


def completion(row: Mapping[str, Any], *, cot: bool = True) -> str:
    """The text the model learns to produce for ``row`` (with or without reasoning)."""
    if cot:
        return str(row["target"])
    return format_triplet(str(row["function"]), "", str(row["answer"]))


def prompt_text(processor: Any, row: Mapping[str, Any]) -> str:
    """The chat-template text of ``row``'s prompt, ending with the assistant turn's opening."""
    images = row["images"]
    prompt = Prompt(str(row["prompt_version"]), str(row["system"]), str(row["user"]), len(images))
    return str(
        processor.apply_chat_template(
            hf_messages(prompt), tokenize=False, add_generation_prompt=True
        )
    )


def encode_row(processor: Any, row: Mapping[str, Any], *, cot: bool = True) -> dict[str, Any]:
    """Model inputs for one row (batch dimension 1), ``labels`` masked to the completion."""
    import torch

    tok = processor.tokenizer
    images = [im.convert("RGB") for im in row["images"]]
    inputs = processor(
        text=[prompt_text(processor, row)], images=images or None, return_tensors="pt"
    )
    n_prompt = int(inputs["input_ids"].shape[1])
    ids = text_tokens(tok, completion(row, cot=cot))
    ids = [*ids, int(tok.convert_tokens_to_ids(END_OF_TURN))]
    out = append_tokens(inputs, ids)
    labels = torch.full_like(out["input_ids"], _IGNORE)
    labels[0, n_prompt:] = torch.tensor(ids, dtype=labels.dtype)
    out["labels"] = labels
    return out


def sft_example(processor: Any, row: Mapping[str, Any], *, cot: bool = True) -> dict[str, Any]:
    """``row`` in TRL's prompt–completion format (``trl.SFTTrainer``: loss on the completion).

    The prompt is the chat-template text exactly as :func:`encode_row` (and the proposer at
    serving time) builds it, image placeholders included; the completion is the same text
    :func:`encode_row` learns, followed by the end-of-turn token; ``images`` are the views.
    """
    return {
        "prompt": prompt_text(processor, row),
        "completion": completion(row, cot=cot) + END_OF_TURN,
        "images": [im.convert("RGB") for im in row["images"]],
    }


def sft_dataset(processor: Any, rows: Iterable[Mapping[str, Any]], *, cot: bool = True) -> Any:
    """The rows as :func:`sft_example` gives them, as an in-memory ``datasets.Dataset``.

    Built in memory (never cached next to the source set), with the views as an ``Image()``
    list column, as ``trl.SFTTrainer`` wants a vision dataset.
    """
    import datasets

    examples = [sft_example(processor, row, cot=cot) for row in rows]
    features = datasets.Features(
        {
            "prompt": datasets.Value("string"),
            "completion": datasets.Value("string"),
            "images": datasets.List(datasets.Image()),
        }
    )
    columns = {key: [e[key] for e in examples] for key in features}
    return datasets.Dataset.from_dict(columns, features=features)


class Collator:
    """Right-pads encoded rows to a multiple of :data:`PAD_MULTIPLE` and batches them.

    Per-token tensors are padded (``input_ids`` with the pad id, masks with 0, labels with
    -100); image tensors are concatenated along their first dimension, as the processors
    produce them for a batch.

    Args:
        pad_id: The tokenizer's padding id.
        multiple: Pad lengths to a multiple of this.
    """

    def __init__(self, pad_id: int, multiple: int = PAD_MULTIPLE) -> None:
        self.pad_id = pad_id
        self.multiple = multiple

    def __call__(self, rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """Batch ``rows`` (each as :func:`encode_row` returns it)."""
        import torch

        longest = max(int(r["input_ids"].shape[1]) for r in rows)
        length = -(-longest // self.multiple) * self.multiple
        batch: dict[str, Any] = {}
        for key in rows[0]:
            values = [r[key] for r in rows]
            if key in ("input_ids", "labels") or key in _PER_TOKEN:
                fill = {"input_ids": self.pad_id, "labels": _IGNORE}.get(key, 0)
                padded = []
                for v in values:
                    shape = (v.shape[0], length - v.shape[1], *v.shape[2:])
                    padded.append(torch.cat([v, torch.full(shape, fill, dtype=v.dtype)], dim=1))
                batch[key] = torch.cat(padded, dim=0)
            elif isinstance(values[0], torch.Tensor):
                batch[key] = torch.cat(values, dim=0)
            else:
                batch[key] = values
        return batch
