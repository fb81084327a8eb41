"""Importing the model stack (torch, transformers) safely next to an OpenGL renderer.

Mesa's EGL and OSMesa drivers (MuJoCo's offscreen rendering in ``sim/``) load the system LLVM
(``libLLVM-*.so``) into the process. triton, which torch's compiler stack imports as soon as
transformers loads its generation code, bundles its own LLVM; loading it *after* Mesa's kills
the process with a segmentation fault inside ``triton._C.libtriton``. (The other order works.)

:func:`prepare` keeps triton out of the process when a system LLVM is already mapped and
triton is not yet loaded: torch then reports that triton is unavailable, which costs nothing
for CPU inference, and xgrammar masks logits with its CPU or plain-torch kernels. Every
heavy import in :mod:`policy` goes through :func:`import_model_stack`.

Example:
    >>> prepare() in (True, False)
    True
"""

from __future__ import annotations

import sys
from typing import Any

from medvla_safety.errors import MissingDependencyError

__all__ = ["import_model_stack", "prepare", "system_llvm_loaded"]


def system_llvm_loaded() -> bool:
    """Whether a shared LLVM library (Mesa's) is mapped into this process (Linux only)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            return any("libLLVM" in line for line in f)
    except OSError:
        return False


def prepare() -> bool:
    """Keep triton out if importing it now would crash; returns whether it was kept out."""
    if "triton" in sys.modules or "torch._dynamo" in sys.modules:
        return sys.modules.get("triton", 0) is None
    if system_llvm_loaded():
        sys.modules["triton"] = None  # type: ignore[assignment]
        return True
    return False


def import_model_stack(what: str) -> tuple[Any, Any]:
    """Import torch and transformers for ``what``, or say how to install them.

    Raises:
        MissingDependencyError: Naming the ``vlm`` extra.
    """
    prepare()
    try:
        import torch
        import transformers
    except ImportError as exc:
        raise MissingDependencyError(what, "vlm", exc.name or "torch") from exc
    return torch, transformers
