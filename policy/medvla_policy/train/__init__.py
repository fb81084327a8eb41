"""Training vision-language proposers on ``datagen`` sets (``medvla-safety train``).

* :mod:`medvla_policy.train.backbones`: random-weight backbones built from configs (Qwen2.5-VL,
  Qwen3-VL, Mllama, PaliGemma) with a locally trained tokenizer;
* :mod:`medvla_policy.train.encode`: rows to model inputs, the loss on the response only;
* :mod:`medvla_policy.train.config`: :class:`~medvla_policy.train.config.TrainConfig` and its
  checks;
* :mod:`medvla_policy.train.data`: the training split as ``train`` reads it;
* :mod:`medvla_policy.train.assemble`: the model to train (backbone or checkpoint, vision aids,
  LoRA);
* :mod:`medvla_policy.train.manifest`: ``medvla_model.json``
  (:class:`medvla_safety.outputs.evidence.learning.ModelManifest`), written last and read by every
  loader;
* :mod:`medvla_policy.train.run`: :func:`~medvla_policy.train.run.train` (transformers ``Trainer``,
  checkpoints and resume, LoRA through PEFT);
* :mod:`medvla_policy.train.cli`: the command.

Nothing heavy is imported here: torch and transformers load when training starts.
"""

from __future__ import annotations

from medvla_policy.train.errors import TrainError

__all__ = ["TrainError"]
