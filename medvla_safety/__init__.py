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
    from medvla_safety.runtime.gate import Decision, Gate
    from medvla_safety.runtime.spec import Spec, load_spec

_LAZY = {
    "Gate": ("medvla_safety.runtime.gate", "Gate"),
    "Decision": ("medvla_safety.runtime.gate", "Decision"),
    "Spec": ("medvla_safety.runtime.spec", "Spec"),
    "load_spec": ("medvla_safety.runtime.spec", "load_spec"),
}


_moved.install()  # old deep paths (medvla_safety.runtime.gate, ...) still import, with a warning


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'medvla_safety' has no attribute {name!r}")
