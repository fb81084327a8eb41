"""The OpenVLA-style baseline: commands as tokens of a vision-language model, decoded greedily.

After Kim et al., "OpenVLA: An Open-Source Vision-Language-Action Model" (2024), at a size
this machine can train:

* **Backbone.** The project's tiny Qwen2.5-VL (:func:`medvla_policy.model.tiny.make_tiny_vlm`: the
  same builder, tokenizer and image-only processor as the learned proposer), random weights.
* **Action tokens.** Each of the 7 command components is discretised into 256 uniform bins
  between its 1st and 99th percentile over the demonstrations (:class:`ActionBins`); the bins
  are 256 tokens added to the vocabulary (``<act_0>`` … ``<act_255>``; OpenVLA overwrites the
  256 least used tokens of Llama's vocabulary, which is the same thing for a model trained
  from scratch).
* **Prompt.** Both views and ``What action should the robot take to {instruction}?`` in the
  chat template; the target is the 7 action tokens (cross-entropy on them only). OpenVLA reads
  no proprioceptive state, and neither does this.
* **Decoding.** Greedy, 7 tokens, with every logit but the bin tokens masked, then each bin
  decoded to its centre.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from medvla_policy.e2e.actions import ActionBins
from medvla_policy.e2e.base import INSTRUCTION
from medvla_policy.model.stack import import_model_stack

__all__ = ["BIN_TOKEN", "OpenVLAStyle"]

torch, transformers = import_model_stack("the OpenVLA-style baseline")

#: The spelling of bin token ``i``.
BIN_TOKEN = "<act_{}>"


def _prompt(processor: Any, instruction: str) -> str:
    content: list[dict[str, Any]] = [{"type": "image"}, {"type": "image"}]
    content.append({"type": "text", "text": f"What action should the robot take to {instruction}?"})
    text: str = processor.apply_chat_template(
        [{"role": "user", "content": content}], tokenize=False, add_generation_prompt=True
    )
    return text


class _BinsOnly(transformers.LogitsProcessor):  # type: ignore[misc,name-defined]
    def __init__(self, allowed: Any) -> None:
        self.allowed = allowed

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        masked = torch.full_like(scores, float("-inf"))
        masked[:, self.allowed] = scores[:, self.allowed]
        return masked


class OpenVLAStyle:
    """The OpenVLA-style low-level policy (``openvla-style-v1``), trainable and runnable.

    Build it with :meth:`from_demos` (training) or :meth:`load` (a checkpoint).
    """

    id = "openvla-style-v1"
    policy_id = "openvla-style-v1"
    default_lr = 5e-4

    def __init__(
        self,
        model: Any,
        processor: Any,
        bins: ActionBins,
        *,
        image_size: int,
        data: Any = None,
        instruction: str = INSTRUCTION,
    ) -> None:
        self.model, self.processor, self.bins = model, processor, bins
        self.image_size = image_size
        self.instruction = instruction
        tok = processor.tokenizer
        self.bin_ids = torch.as_tensor(
            tok.convert_tokens_to_ids([BIN_TOKEN.format(i) for i in range(bins.n_bins)])
        )
        self.first_bin = int(self.bin_ids[0])
        self.prompt = _prompt(processor, instruction)
        self._data = data
        if data is not None:
            self._targets = bins.encode(data.actions)

    @classmethod
    def from_demos(cls, data: Any, *, seed: int = 0) -> OpenVLAStyle:
        """A fresh tiny Qwen2.5-VL with the bin tokens, and bins fitted to the demonstrations."""
        from medvla_policy.model.hf_processor import load_processor
        from medvla_policy.model.tiny import make_tiny_vlm

        size = int(data.images.shape[2])
        tmp = Path(tempfile.mkdtemp(prefix="openvla-style-"))
        try:
            make_tiny_vlm(tmp, seed=seed, max_pixels=size * size)
            processor = load_processor(tmp)
            model = transformers.Qwen2_5_VLForConditionalGeneration.from_pretrained(
                tmp, trust_remote_code=False
            )
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        bins = ActionBins.fit(data.actions)
        tok = processor.tokenizer
        tok.add_tokens([BIN_TOKEN.format(i) for i in range(bins.n_bins)], special_tokens=True)
        model.resize_token_embeddings((len(tok) + 63) // 64 * 64)
        return cls(model, processor, bins, image_size=size, data=data)

    def parameters(self) -> Any:
        """The model's parameters."""
        return self.model.parameters()

    def _inputs(self, views: list[list[Any]], targets: np.ndarray | None) -> Any:
        suffix = (
            ["".join(BIN_TOKEN.format(int(b)) for b in row) for row in targets]
            if targets is not None
            else [""] * len(views)
        )
        texts = [self.prompt + s for s in suffix]
        images = [img for pair in views for img in pair]
        return self.processor(text=texts, images=images, return_tensors="pt", padding=True)

    def loss(self, rows: np.ndarray) -> Any:
        """Cross-entropy on the 7 action tokens of demonstration rows ``rows``."""
        from PIL import Image

        self.model.train()
        views = [[Image.fromarray(v) for v in self._data.images[i]] for i in rows]
        targets = self._targets[rows]
        batch = self._inputs(views, targets)
        labels = torch.full_like(batch["input_ids"], -100)
        n = targets.shape[1]
        labels[:, -n:] = batch["input_ids"][:, -n:]
        out = self.model(**batch, labels=labels)
        return out.loss

    def save(self, directory: Path) -> None:
        """Write the model, the processor and ``bins.json``."""
        self.model.save_pretrained(directory)
        self.processor.save_pretrained(directory)
        meta = {"bins": self.bins.to_json(), "image_size": self.image_size}
        (directory / "openvla.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")

    def restore(self, directory: Path) -> None:
        """Take the weights of a checkpoint written by :meth:`save` (to resume training)."""
        saved = transformers.Qwen2_5_VLForConditionalGeneration.from_pretrained(
            directory, trust_remote_code=False
        )
        self.model.load_state_dict(saved.state_dict())

    @classmethod
    def load(cls, directory: Path) -> OpenVLAStyle:
        """Load a checkpoint written by :meth:`save`."""
        from medvla_policy.model.hf_processor import load_processor

        meta = json.loads((directory / "openvla.json").read_text(encoding="utf-8"))
        processor = load_processor(directory)
        model = transformers.Qwen2_5_VLForConditionalGeneration.from_pretrained(
            directory, trust_remote_code=False
        )
        model.eval()
        return cls(
            model, processor, ActionBins.from_json(meta["bins"]), image_size=meta["image_size"]
        )

    # -- the low-level policy -----------------------------------------------------------------

    def reset(self) -> None:
        """Nothing is carried between steps."""

    def tokens(self, views: list[Any]) -> np.ndarray:
        """The 7 bin indices greedy decoding picks for two PIL views."""
        self.model.eval()
        batch = self._inputs([views], None)
        n = len(self.bins.low)
        with torch.no_grad():
            out = self.model.generate(
                **batch,
                max_new_tokens=n,
                min_new_tokens=n,
                do_sample=False,
                logits_processor=transformers.LogitsProcessorList([_BinsOnly(self.bin_ids)]),
            )
        new = out[0, batch["input_ids"].shape[1] :].numpy()
        return np.asarray(new - self.first_bin, dtype=np.int64)

    def act(self, observation: Any) -> np.ndarray:
        """The command for one observation (both views; the state is not read)."""
        from medvla_policy.e2e.demos import resize_view

        views = [resize_view(v, self.image_size) for v in observation.images]
        return self.bins.decode(self.tokens(views))

    def close(self) -> None:
        """Nothing to release."""
