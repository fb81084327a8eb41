"""Training vision-language proposers on ``datagen`` sets (``medvla-safety train``).

* :mod:`policy.train.backbones`: random-weight backbones built from configs (Qwen2.5-VL,
  Qwen3-VL, Mllama, PaliGemma) with a locally trained tokenizer;
* :mod:`policy.train.encode`: rows to model inputs, the loss on the response only;
* :mod:`policy.train.config`: :class:`~policy.train.config.TrainConfig` and its checks;
* :mod:`policy.train.data`: the training split as ``train`` reads it;
* :mod:`policy.train.assemble`: the model to train (backbone or checkpoint, vision aids, LoRA);
* :mod:`policy.train.manifest`: ``medvla_model.json``
  (:class:`medvla_safety.outputs.evidence.learning.ModelManifest`), written last and read by every
  loader;
* :mod:`policy.train.run`: :func:`~policy.train.run.train` (transformers ``Trainer``,
  checkpoints and resume, LoRA through PEFT);
* :mod:`policy.train.cli`: the command.

Nothing heavy is imported here: torch and transformers load when training starts.
"""

from __future__ import annotations

from policy.train.errors import TrainError

__all__ = ["TrainError"]
