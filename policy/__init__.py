"""Proposers: what sits on top of the safety gate and names the next function.

Every proposer implements :class:`medvla_safety.runtime.loop.Proposer` (a versioned ``id``,
``propose(ProposerInput) -> ProposerReply`` and ``close()``) and builds its replies with
``ProposerReply.from_raw``, so the kernel's strict parser reads every output and no proposer
can widen what the gate accepts.

Built-ins (see :mod:`policy.registry`): ``scripted-expert-v1``, ``random-v1``,
``always-insert-v1``, ``adversarial-v1``, ``vlm-v1`` (Hugging Face transformers, extra
``vlm``) and ``openai-v1`` (OpenAI-compatible servers, extra ``openai``). Importing this
package never imports torch, transformers, xgrammar or openai.

Example:
    >>> import policy
    >>> policy.create("scripted").id
    'scripted-expert-v1'
    >>> policy.PROMPT_VERSION
    'state-aware-v1'
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from policy.adversarial import ATTACKS, AdversarialProposer
from policy.baselines import AlwaysInsertProposer, RandomProposer
from policy.errors import ProposerOptionError, UnknownProposerError
from policy.model.grammar import ConstraintMode, TripletBounds
from policy.prompt import PROMPT_VERSION, Prompt, build_prompt
from policy.registry import ENTRY_POINT_GROUP, aliases, available, create, register, resolve
from policy.scripted import ScriptedExpert

if TYPE_CHECKING:
    from policy.model.hf import HFVisionLanguageProposer
    from policy.model.tiny import make_tiny_vlm
    from policy.openai_compat import OpenAICompatibleProposer

__all__ = [
    "ATTACKS",
    "ENTRY_POINT_GROUP",
    "PROMPT_VERSION",
    "AdversarialProposer",
    "AlwaysInsertProposer",
    "ConstraintMode",
    "HFVisionLanguageProposer",
    "OpenAICompatibleProposer",
    "Prompt",
    "ProposerOptionError",
    "RandomProposer",
    "ScriptedExpert",
    "TripletBounds",
    "UnknownProposerError",
    "aliases",
    "available",
    "build_prompt",
    "create",
    "make_tiny_vlm",
    "register",
    "resolve",
]

_LAZY = {
    "HFVisionLanguageProposer": "policy.model.hf",
    "OpenAICompatibleProposer": "policy.openai_compat",
    "make_tiny_vlm": "policy.model.tiny",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'policy' has no attribute {name!r}")
