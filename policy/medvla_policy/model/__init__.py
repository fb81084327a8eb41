"""The model internals behind the proposers.

Hugging Face loading and processors, vision aids, speculative and constrained
decoding, the grammar, the tiny test models, camera frames, the model folder checks
and the safe import of the model stack. Import rule: no workflow of the policy side
(medvla_policy.data, medvla_policy.train, medvla_policy.e2e; tests/test_layers.py).
"""
