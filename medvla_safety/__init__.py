"""medvla-safety: a safety kernel for vision-language models that drive medical robots.

It is formal-verification-first: the gate enforces guards proved with Z3. The kernel imports
nothing heavy: the runtime gate needs neither a solver nor a model.

Example:
    >>> import time
    >>> from medvla_safety import Gate
    >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
    >>> state = {**gate.spec.example_state(), "timestamp": time.time()}
    >>> sorted(gate.allowed(state))[:2]
    ['E_STOP', 'REINITIALIZE_RANGE']
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from medvla_safety import _moved

__version__ = "0.1.0"

__all__ = ["Decision", "Gate", "Spec", "__version__", "load_spec"]

if TYPE_CHECKING:
    from medvla_safety.gate import Decision, Gate
    from medvla_safety.spec import Spec, load_spec

_LAZY = {
    "Gate": ("medvla_safety.gate", "Gate"),
    "Decision": ("medvla_safety.gate", "Decision"),
    "Spec": ("medvla_safety.spec", "Spec"),
    "load_spec": ("medvla_safety.spec", "load_spec"),
}


_moved.install()  # old deep paths (medvla_safety.gate, ...) still import, with a warning


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'medvla_safety' has no attribute {name!r}")
