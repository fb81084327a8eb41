"""The shared table of example expressions, evaluated by every backend."""

from __future__ import annotations

from fractions import Fraction

from medvla_safety.runtime.expr import BOOL, INT, REAL, Scope, VarInfo, enum_type
from medvla_safety.runtime.expr.nodes import Const

PHASE = enum_type("phase", ("preparing", "aligning", "complete"))

SCOPE = Scope(
    variables={
        "x": VarInfo("x", REAL, lo=-10, hi=10),
        "y": VarInfo("y", REAL, lo=-10, hi=10),
        "n": VarInfo("n", INT, lo=0, hi=12),
        "ok": VarInfo("ok", BOOL),
        "flag": VarInfo("flag", BOOL),
        "phase": VarInfo("phase", PHASE),
    },
    constants={
        "lo": Const("lo", Fraction(7, 20), type=REAL),
        "tol": Const("tol", Fraction(10), type=REAL),
        "margin": Const("margin", Fraction(5, 2), type=REAL),
        "k": Const("k", 3, type=INT),
        "on": Const("on", True, type=BOOL),
    },
)

ENV = {"x": 0.35, "y": -2.5, "n": 4, "ok": True, "flag": False, "phase": "aligning"}

# (expression, expected value in ENV)
EXAMPLES: list[tuple[str, object]] = [
    ("true", True),
    ("ok and not flag", True),
    ("ok or flag", True),
    ("flag implies x > 100", True),
    ("x >= lo", False),  # the float 0.35 is just below 7/20
    ("x <= lo", True),
    ("x == lo", False),
    ("x != lo", True),
    ("abs(y) <= tol - margin", True),
    ("abs(y) < margin", False),
    ("-x < 0", True),
    ("x + 0.1 <= 0.45", True),  # exact: the float 0.35 is below 7/20, so the sum is below 9/20
    ("x * 2 > 0.7", False),
    ("x / 2 < 0.175", True),
    ("n + 1 <= k + 2", True),
    ("n - k == 1", True),
    ("min(x, y) == y", True),
    ("max(x, y) == x", True),
    ("phase == 'aligning'", True),
    ("phase != 'complete'", True),
    ("(if ok then x else y) > 0", True),
    ("if flag then n else k", 3),
    ("ok == flag", False),
    ("on", True),
    ("n", 4),
    ("abs(y)", Fraction(5, 2)),
    ("x - y", Fraction(0.35) + Fraction(5, 2)),
    ("if ok then 'complete' else phase", "complete"),
    ("n * 2 >= 8 and 2 * n <= 8", True),
    # an int against a bound no int equals: == and != are decided, the others round the bound
    ("n == 4.5", False),
    ("n != 4.5", True),
    ("n <= 4.5", True),
    ("n > 4.5", False),
    ("n >= 3.5", True),
    ("n < 3.5", False),
    # a real against a bound no float equals (7/20): rounded outward, never across it
    ("x < lo", True),
    ("x > lo", False),
    # int arithmetic stays int in every backend (z3 too: no conversion to reals)
    ("n + k", 7),
    ("n * k - 1", 11),
]
