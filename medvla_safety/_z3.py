"""Loading Z3, with a clear error where loading it would crash the process.

Mesa's software OpenGL (llvmpipe, which MuJoCo's offscreen renderer uses on a CPU) maps
LLVM's C++ runtime into the process. A libz3 loaded *after* that binds some of its C++
template code to LLVM's copies and aborts (``std::bad_variant_access``) the first time it
formats a number. Loaded *before*, it is fine. So: if LLVM is already mapped and Z3 is not,
refuse with a message instead of letting the process die. ``sim`` loads Z3 first for you.
"""

from __future__ import annotations

import sys

from medvla_safety.errors import MedVLAError

__all__ = ["z3"]


def _llvm_mapped() -> bool:
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return any("libLLVM" in line for line in maps)
    except OSError:
        return False


if "z3" not in sys.modules and _llvm_mapped():
    raise MedVLAError(
        "Z3 cannot be loaded after an OpenGL renderer (Mesa/LLVM) in the same process: it "
        "would crash. Import medvla_safety.analysis.prove (or z3) before creating the renderer, or "
        "prove in a separate process"
    )

import z3  # noqa: E402 - after the check above
