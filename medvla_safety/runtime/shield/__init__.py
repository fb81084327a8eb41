"""The shield: the spec's proved gate judging the low-level commands of a policy.

A controller that embeds it needs no policy package and no numpy.

Example:
    >>> from medvla_safety.runtime.shield import load_shield
    >>> [m.function for m in load_shield().classify([0, 0, -60, 0, 0, 0, 0], 450.0)]
    ['INSERT']
"""

from __future__ import annotations

from medvla_safety.runtime.shield.map import Match, ShieldError, ShieldMap, load_shield

__all__ = ["Match", "ShieldError", "ShieldMap", "load_shield"]
