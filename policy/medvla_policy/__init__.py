"""Proposers: what sits on top of the safety gate and names the next function.

Every proposer implements :class:`medvla_safety.runtime.loop.Proposer` (a versioned ``id``,
``propose(ProposerInput) -> ProposerReply`` and ``close()``) and builds its replies with
``ProposerReply.from_raw``, so the kernel's strict parser reads every output and no proposer
can widen what the gate accepts.

Built-ins (see :mod:`medvla_policy.registry`): ``scripted-expert-v1``, ``random-v1``,
``always-insert-v1``, ``adversarial-v1``, ``vlm-v1`` (Hugging Face transformers, extra
``vlm``) and ``openai-v1`` (OpenAI-compatible servers, extra ``openai``). Importing this
package never imports torch, transformers, xgrammar or openai.

Example:
    >>> import medvla_policy as policy
    >>> policy.create("scripted").id
    'scripted-expert-v1'
    >>> policy.PROMPT_VERSION
    'state-aware-v1'
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from medvla_policy.adversarial import ATTACKS, AdversarialProposer
from medvla_policy.baselines import AlwaysInsertProposer, RandomProposer
from medvla_policy.errors import ProposerOptionError, UnknownProposerError
from medvla_policy.model.grammar import ConstraintMode, TripletBounds
from medvla_policy.prompt import PROMPT_VERSION, Prompt, build_prompt
from medvla_policy.registry import ENTRY_POINT_GROUP, aliases, available, create, register, resolve
from medvla_policy.scripted import ScriptedExpert

if TYPE_CHECKING:
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.model.tiny import make_tiny_vlm
    from medvla_policy.openai_compat import OpenAICompatibleProposer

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
    "HFVisionLanguageProposer": "medvla_policy.model.hf",
    "OpenAICompatibleProposer": "medvla_policy.openai_compat",
    "make_tiny_vlm": "medvla_policy.model.tiny",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'policy' has no attribute {name!r}")
