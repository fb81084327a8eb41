"""One set of assumptions: the environment's per-cycle drift against the time section's rate.

A drifting hidden variable ``h`` is described twice in a spec with a ``time:`` section: by its
rate (``time.drift_per_s.h``: what the ``during_execution`` proofs, the gate and the shield
assume between a state's measurement and the end of the execution decided on it), and by an
environment rule ``abs(next(h) - h) <= c`` (what one cycle of the transition system may move
it). The time section bounds how long a cycle can last, from a state's measurement to the end
of the function decided on it: ``W = max_state_age_s + max_clock_skew_s + max(duration_s)``.
Over ``W`` the rate lets ``h`` move at most ``rate × W``, so a per-cycle bound above that
admits drift the time proofs rule out: a plant, fault schedule or fuzzer built to the
environment rule would break the insertion's proof while staying "within the spec". The
loader refuses such a spec (:func:`check_drift_consistency`), each contradiction located at
the rule, with both figures. A hidden variable the time section does not list has rate 0
there (it keeps its value over the window), so a per-cycle bound above 0 on it contradicts it
too. Rules of any other shape are not compared (they are not a per-cycle bound on one
variable's change).

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> [(b.variable, str(b.per_cycle), str(b.allowed)) for b in drift_bounds(spec)]
    [('true_err_x_um', '87/200', '87/200'), ('true_err_y_um', '87/200', '87/200')]
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

from medvla_safety.runtime.expr.nodes import Abs, And, Arith, Cmp, Const, Expr, Lit, Var, walk
from medvla_safety.runtime.spec.compiled import EnvRule, Timing

if TYPE_CHECKING:
    from medvla_safety.runtime.spec.compiled import Spec
    from medvla_safety.runtime.spec.compiler.context import CompileContext

__all__ = ["DriftBound", "check_drift_consistency", "cycle_window_s", "drift_bounds"]


@dataclass(frozen=True)
class DriftBound:
    """A per-cycle drift bound of the environment, beside what the time section allows.

    Attributes:
        rule: The environment rule's id.
        variable: The hidden variable it bounds.
        per_cycle: The most it may change in one cycle, by the rule.
        rate: Its drift rate (``time.drift_per_s``; 0 when the time section omits it).
        window_s: The longest cycle the time section allows (:func:`cycle_window_s`).
        allowed: ``rate × window_s``: the most it can change in one cycle, by the rate.
    """

    rule: str
    variable: str
    per_cycle: Fraction
    rate: Fraction
    window_s: Fraction
    allowed: Fraction

    @property
    def consistent(self) -> bool:
        """Whether the rule admits no more drift than the rate does over a cycle."""
        return self.per_cycle <= self.allowed


def cycle_window_s(timing: Timing) -> Fraction:
    """The longest a cycle can last by the time section, from measurement to end of execution.

    ``max_state_age_s + max_clock_skew_s`` plus the longest declared ``duration_s`` (0 when
    none is declared): the window the ``during_execution`` proofs cover.
    """
    longest = max(timing.duration_s.values(), default=Fraction(0))
    return timing.max_state_age_s + timing.max_clock_skew_s + longest


def _constant(node: Expr) -> Fraction | None:
    """The exact value of ``node`` when it reads no variable (a numeral or constants)."""
    if any(isinstance(n, Var) for n in walk(node)):
        return None
    if not all(isinstance(n, (Lit, Const, Arith)) for n in walk(node)):
        return None
    from medvla_safety.runtime.expr.reference import evaluate

    try:
        value = evaluate(node, {})
    except Exception:  # not a number the reference evaluator can give: not a bound
        return None
    if isinstance(value, bool) or not isinstance(value, (int, Fraction)):
        return None
    return Fraction(value)


def _changed(node: Expr) -> str | None:
    """``h`` when ``node`` is ``abs(next(h) - h)`` or ``abs(h - next(h))``."""
    if not isinstance(node, Abs) or not isinstance(node.arg, Arith) or node.arg.op != "-":
        return None
    a, b = node.arg.left, node.arg.right
    if isinstance(a, Var) and isinstance(b, Var) and a.name == b.name and a.next != b.next:
        return a.name
    return None


def _per_cycle(expr: Expr) -> Iterator[tuple[str, Fraction]]:
    """Each ``(h, c)`` for a conjunct ``abs(next(h) - h) <= c`` (or ``<``, or mirrored)."""
    parts: Sequence[Expr] = expr.args if isinstance(expr, And) else (expr,)
    for part in parts:
        if isinstance(part, And):
            yield from _per_cycle(part)
            continue
        if not isinstance(part, Cmp):
            continue
        if part.op in ("<=", "<"):
            var, bound = _changed(part.left), _constant(part.right)
        elif part.op in (">=", ">"):
            var, bound = _changed(part.right), _constant(part.left)
        else:
            continue
        if var is not None and bound is not None:
            yield var, bound


def _bounds(
    environment: Sequence[EnvRule], timing: Timing, hidden: set[str]
) -> Iterator[DriftBound]:
    window = cycle_window_s(timing)
    for rule in environment:
        for var, per_cycle in _per_cycle(rule.expr):
            if var not in hidden:
                continue
            rate = timing.drift_per_s.get(var, Fraction(0))
            yield DriftBound(rule.id, var, per_cycle, rate, window, rate * window)


def drift_bounds(spec: Spec) -> tuple[DriftBound, ...]:
    """The per-cycle drift bounds of ``spec``'s environment on hidden variables, with the rate's.

    Empty for a spec without a time section (it has no rate to compare with).
    """
    if spec.timing is None:
        return ()
    hidden = {n for n, v in spec.variables.items() if v.kind == "hidden"}
    return tuple(_bounds(spec.environment, spec.timing, hidden))


def check_drift_consistency(
    ctx: CompileContext, environment: Sequence[EnvRule], timing: Timing | None
) -> None:
    """Report every per-cycle drift bound the time section's rate contradicts.

    Called by the compiler once the environment and the time section are compiled: each
    contradiction is a located issue at its environment rule, so the spec does not load.
    """
    if timing is None:
        return
    hidden = {n for n, v in ctx.variables.items() if v.kind == "hidden"}
    where = {raw.id: i for i, raw in reversed(list(enumerate(ctx.model.environment)))}
    for b in _bounds(environment, timing, hidden):
        if b.consistent:
            continue
        rate = f"{float(b.rate):g} per s" if b.rate else "0 per s (it is not in time.drift_per_s)"
        ctx.issue(
            f"environment rule {b.rule!r} lets {b.variable} drift {float(b.per_cycle):g} per "
            f"cycle, but the time section lets it drift {rate}: at most "
            f"{float(b.allowed):g} over the longest cycle ({float(b.window_s):g} s = "
            "max_state_age_s + max_clock_skew_s + the longest duration_s); the two figures "
            "must describe one world",
            ("environment", where.get(b.rule, 0), "rule"),
            f"lower the per-cycle bound to at most {float(b.allowed):g}, or raise "
            f"time.drift_per_s.{b.variable} to at least "
            f"{float(b.per_cycle / b.window_s):g} (and re-prove the margins it feeds)",
        )
