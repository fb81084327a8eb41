"""k-induction with bounded model checking, over the encoding of one spec.

For a property Q (of one state, or of one step), the base case searches every path from an
initial state up to depth k for a violation (a real counterexample: REFUTED); the induction
step shows that k consecutive states (steps) satisfying Q, the domains, the assumptions and the
invariants proved so far (lemmas) cannot be followed by one that violates it (PROVED). When
neither settles it up to ``k_max`` the verdict is UNKNOWN, with the counterexample to
induction for the person who must add a lemma.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, cast

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.encoding import Encoding, Named
from medvla_safety.analysis.prove.results import PropertyResult, Trace, TraceStep, Verdict
from medvla_safety.analysis.prove.solver import SolverOptions, make_solver
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.expr.reference import explain
from medvla_safety.runtime.expr.text import show_value, to_text
from medvla_safety.runtime.spec.compiled import Property, Spec

__all__ = ["Prover"]

Q = Callable[["_Path", int], Any]
"""A property at position i of a path: a Z3 term over the path's states (and step i)."""


@dataclass
class _Check:
    result: Any  # z3.sat / unsat / unknown
    model: Any = None
    core: tuple[str, ...] = ()
    reason: str | None = None
    rational_only: bool = False


class _Path:
    """A path s_0 … s_n in one incremental solver; step i is active under literal act_i."""

    def __init__(self, enc: Encoding, options: SolverOptions, prefix: str, with_init: bool) -> None:
        self.enc = enc
        self.prefix = prefix
        self.with_init = with_init
        self.solver = make_solver(options, enc.ctx)
        self.acts: list[Any] = []
        self.n = 0
        self.lemmas: list[tuple[str, Expr]] = []
        # look for a model of floats for each sat answer (traces that replay on the gate)
        self.float_models = True
        self._distinct: dict[tuple[int, int], Any] = {}

    def tag(self, i: int) -> str:
        return f"{self.prefix}{i}"

    def state(self, i: int) -> dict[str, Any]:
        self.ensure(i + 1)
        return self.enc.vars(self.tag(i))

    def action(self, i: int) -> Any:
        self.ensure(i + 2)
        return self.enc.label(self.tag(i))

    def ensure(self, n_states: int) -> None:
        enc = self.enc
        while self.n < n_states:
            i = self.n
            if i == 0:
                s0 = enc.vars(self.tag(0))
                facts: list[Named] = enc.state_facts(s0)
                if self.with_init:
                    facts += enc.init(s0)
                enc.assert_named(self.solver, facts)
            else:
                act = self.enc.boolean(f"act|{self.prefix}{i - 1}")
                enc.assert_named(
                    self.solver,
                    enc.step(self.tag(i - 1), f"{self.prefix}m{i - 1}", self.tag(i)),
                    guard=act,
                )
                self.acts.append(act)
            s = enc.vars(self.tag(i))
            for name, expr in self.lemmas:
                enc.assert_named(self.solver, [(f"lemma:{name}", enc.term(expr, s))])
            self.n += 1

    def distinct(self, i: int, j: int) -> Any:
        """States i and j of this path differ in some variable."""
        if (i, j) not in self._distinct:
            a, b = self.state(i), self.state(j)
            self._distinct[i, j] = self.enc.disj(a[n] != b[n] for n in self.enc.spec.variables)
        return self._distinct[i, j]

    def add_lemma(self, name: str, expr: Expr) -> None:
        self.lemmas.append((name, expr))
        for i in range(self.n):
            s = self.enc.vars(self.tag(i))
            self.enc.assert_named(self.solver, [(f"lemma:{name}", self.enc.term(expr, s))])

    def check(self, n_states: int, extra: Iterable[Any]) -> _Check:
        """Is there a path of ``n_states`` states satisfying ``extra``?"""
        self.ensure(n_states)
        self.solver.push()
        try:
            for c in extra:
                self.solver.add(c)
            tracks = list(self.enc.tracks.values())
            assumptions = tracks + self.acts[: max(n_states - 1, 0)]
            res = z3_terms.check(self.solver, assumptions)
            if res == z3.sat:
                if not self.float_models:
                    return _Check(res, model=self.solver.model())
                model, exact_only = self._float_model(n_states, assumptions)
                return _Check(res, model=model, rational_only=exact_only)
            if res == z3.unsat:
                # by AST id: printing every literal (str) costs more than the check itself
                names = {lit.get_id(): n for n, lit in self.enc.tracks.items()}
                core = tuple(
                    sorted(
                        names[c.get_id()] for c in self.solver.unsat_core() if c.get_id() in names
                    )
                )
                return _Check(res, core=core)
            return _Check(res, reason=self.solver.reason_unknown())
        finally:
            self.solver.pop()

    def _float_model(self, n_states: int, assumptions: list[Any]) -> tuple[Any, bool]:
        """A model whose real values are floats, so the trace replays exactly on the gate.

        Solvers like boundary values (exposure exactly 7/20), which no float equals; the
        gate, being exact, would then judge the replayed state differently. Real variables
        are tried on coarse-to-fine binary grids; then each gate-visible real is snapped to
        the nearest float below or above its exact value (the solver picks which) and the
        path re-checked. When neither fits, the exact model is kept and flagged (True): the
        violation exists over the rationals only, near this state.
        """
        first = self.solver.model()
        reals = [
            t for i in range(n_states) for t in self.enc.vars(self.tag(i)).values() if z3.is_real(t)
        ]
        if not reals:
            return first, False
        for bits in (2, 6, 10, 20):
            self.solver.push()
            try:
                scale = z3.RealVal(2**bits, self.enc.ctx)
                for k, t in enumerate(reals):
                    grid = z3.Int(f"grid|{bits}|{k}", self.enc.ctx)
                    self.solver.add(t * scale == z3.ToReal(grid))
                if self.solver.check(*assumptions) == z3.sat:
                    return self.solver.model(), False
            finally:
                self.solver.pop()
        snapped = self._snapped(first, n_states, assumptions)
        return (first, True) if snapped is None else (snapped, False)

    def _snapped(self, model: Any, n_states: int, assumptions: list[Any]) -> Any:
        """A model with every gate-visible real at a float next to its value in ``model``."""
        import math
        from fractions import Fraction

        self.solver.push()
        try:
            for i in range(n_states):
                terms = self.enc.vars(self.tag(i))
                for name, v in self.enc.spec.variables.items():
                    t = terms[name]
                    if v.kind == "hidden" or not z3.is_real(t):
                        continue
                    q = Fraction(model.eval(t, model_completion=True).as_fraction())
                    near = float(q)
                    if Fraction(near) == q:
                        options = [near]
                    elif Fraction(near) < q:
                        options = [near, math.nextafter(near, math.inf)]
                    else:
                        options = [math.nextafter(near, -math.inf), near]
                    self.solver.add(
                        z3.Or(*[t == _real(Fraction(f), self.enc.ctx) for f in options])
                    )
            if self.solver.check(*assumptions) == z3.sat:
                return self.solver.model()
            return None
        finally:
            self.solver.pop()

    def trace(
        self,
        model: Any,
        n_states: int,
        kind: str,
        explanation: tuple[str, ...] = (),
        rational_only: bool = False,
    ) -> Trace:
        steps = []
        for i in range(n_states):
            action = self.enc.label_value(model, self.tag(i)) if i < n_states - 1 else None
            steps.append(TraceStep(i, self.enc.state_values(model, self.tag(i)), action))
        hidden = tuple(n for n, v in self.enc.spec.variables.items() if v.kind == "hidden")
        return Trace(kind, tuple(steps), self.with_init, explanation, hidden, rational_only)


def _real(q: Any, ctx: Any) -> Any:
    return z3.Q(q.numerator, q.denominator, ctx)


class _View:
    """Fixed states and one action, seen through the path interface of a property ``Q``."""

    def __init__(self, states: list[dict[str, Any]], action: Any) -> None:
        self.states = states
        self.act = action

    def state(self, i: int) -> dict[str, Any]:
        return self.states[i]

    def action(self, i: int) -> Any:
        assert i == 0
        return self.act


class Prover:
    """Proves every property of one spec. Use :func:`medvla_safety.analysis.prove.prove`.

    With ``float_models=False`` a sat answer keeps the solver's exact model: verdicts are the
    same, but a trace's values need not be floats and ``rational_only`` is not determined
    (mutation analysis reads verdicts only).
    """

    def __init__(self, spec: Spec, options: SolverOptions, *, float_models: bool = True) -> None:
        self.spec = spec
        self.options = options
        self.enc = Encoding(spec)
        self.base = _Path(self.enc, options, "s", with_init=True)
        self.ind = _Path(self.enc, options, "i", with_init=False)
        self.base.float_models = self.ind.float_models = float_models
        # the recovery checks' solver (facts and lemmas) and how many lemmas it holds
        self.recovery_solver: tuple[Any, int] | None = None
        # the ids of the properties PROVED so far (the world-moved check keeps their steps)
        self.proved: set[str] = set()
        # (SMT-LIB text or None, core) of the invariant Spacer found for the last property
        self.last_invariant: tuple[str | None, tuple[str, ...]] | None = None
        # world_moved.steps_keep_them's answer for a set of proved properties (the reset and
        # world-moved checks both ask it)
        self.steps_kept: dict[tuple[Any, ...], Any] = {}

    # ---- the core loop --------------------------------------------------------------------
    def k_induction(
        self,
        q: Q,
        span: int,
        explain_fail: Callable[[Trace], tuple[str, ...]] | None = None,
        negated: Q | None = None,
        *,
        spacer: bool = True,
    ) -> tuple[Verdict, int | None, Trace | None, tuple[str, ...], str | None]:
        """(verdict, k, trace, core, reason) for property ``q`` (span 0: state, 1: step).

        ``negated``, when given, is the violation at the last position written with tracked
        parts (so the unsat core can name them); it must be equivalent to ``Not(q)``, or
        imply it (then ``q`` serves only as the induction hypothesis, weaker than the
        property, which is sound, and ``spacer`` must be False: Spacer proves ``q`` itself).
        """
        neg = negated or (lambda p, i: z3.Not(q(p, i)))
        reason = None
        cti_model: tuple[Any, int] | None = None
        self.last_invariant = None
        for k in range(self.options.k_max + 1):
            n = k + 1 + span
            base = self.base.check(n, [neg(self.base, k)])
            if base.result == z3.sat:
                return Verdict.REFUTED, k, self._counterexample(base, n, explain_fail), (), None
            if base.result != z3.sat and base.result != z3.unsat:
                reason = base.reason or "unknown"
            # simple paths: the k+1 states s_0..s_k up to the violation are pairwise
            # distinct (a shortest path to a state where the property fails, or from which
            # a violating step leaves, repeats no state), which makes k-induction complete
            # for finite-state specs. The state after a violating step (span 1) is left
            # free: the step may lead back to a state seen before, or stay put (a stutter).
            distinct = [self.ind.distinct(i, j) for j in range(k + 1) for i in range(j)]
            step = self.ind.check(
                n, [q(self.ind, i) for i in range(k)] + [neg(self.ind, k), *distinct]
            )
            if step.result == z3.unsat:
                if reason is None:
                    return Verdict.PROVED, k, None, step.core, None
                # the induction step holds but a shallower base case was not settled
                return Verdict.UNKNOWN, k, None, step.core, reason
            if step.result == z3.sat:
                # read only if the verdict ends UNKNOWN (a model outlives the solver's scope)
                cti_model = (step.model, n)
            else:
                reason = step.reason or "unknown"
        # Not k-inductive: let Spacer look for an inductive invariant that implies it.
        if reason is None and self.options.spacer and spacer:
            from medvla_safety.analysis.prove.spacer import find_invariant

            found = find_invariant(
                self.enc,
                self.ind.lemmas,
                lambda pre, post, act: z3.Not(q(cast(_Path, _View([pre, post], act)), 0)),
                span,
                self.options.timeout_ms,
            )
            if found is not None:
                text, core, _note = found
                self.last_invariant = (text, core)
                return Verdict.PROVED, None, None, core, None
        # Keep searching for a real counterexample, deeper.
        searched = self.options.k_max
        for k in range(self.options.k_max + 1, self.options.bmc_depth + 1):
            n = k + 1 + span
            base = self.base.check(n, [neg(self.base, k)])
            if base.result == z3.sat:
                return Verdict.REFUTED, k, self._counterexample(base, n, explain_fail), (), None
            if base.result != z3.unsat:
                reason = base.reason or "unknown"
                break
            searched = k
        why = reason or (
            f"not k-inductive for k <= {self.options.k_max} and no counterexample within depth "
            f"{searched}; a supporting invariant (lemma) may be needed"
        )
        cti = None
        if cti_model is not None:
            cti = self.ind.trace(*cti_model, "counterexample-to-induction")
        if cti is not None and explain_fail is not None:
            cti = Trace(cti.kind, cti.steps, False, explain_fail(cti), cti.hidden)
        return Verdict.UNKNOWN, None, cti, (), why

    def _counterexample(
        self, check: _Check, n: int, explain_fail: Callable[[Trace], tuple[str, ...]] | None
    ) -> Trace:
        trace = self.base.trace(check.model, n, "counterexample", rational_only=check.rational_only)
        if explain_fail is None:
            return trace
        return Trace(
            trace.kind, trace.steps, True, explain_fail(trace), trace.hidden, trace.rational_only
        )

    def find(self, goal: Q, depth: int) -> tuple[Verdict | None, Trace | None, int, str | None]:
        """Search a path from an initial state to a state satisfying ``goal``.

        Returns (None, witness, depth found, None) when found; otherwise the verdict of
        "``goal`` is unreachable" (PROVED means it is unreachable), with the depth searched.
        """
        reason = None
        for j in range(depth + 1):
            r = self.base.check(j + 1, [goal(self.base, j)])
            if r.result == z3.sat:
                return None, self.base.trace(r.model, j + 1, "witness"), j, None
            if r.result != z3.unsat:
                reason = r.reason or "unknown"
        verdict, _k, _t, _c, why = self.k_induction(lambda p, i: z3.Not(goal(p, i)), 0)
        if verdict is Verdict.PROVED and reason is None:
            return Verdict.PROVED, None, depth, None
        return Verdict.UNKNOWN, None, depth, why or reason

    # ---- helpers --------------------------------------------------------------------------
    def state_q(self, expr: Expr) -> Q:
        """The state property ``expr`` at each position of a path."""
        return lambda p, i: self.enc.term(expr, p.state(i))

    def explain_state(self, expr: Expr, intro: str) -> Callable[[Trace], tuple[str, ...]]:
        """Lines explaining why ``expr`` fails in a trace's last state."""

        def run(trace: Trace) -> tuple[str, ...]:
            last = trace.steps[-1].state
            lines = [intro.format(i=trace.steps[-1].index)]
            for f in explain(expr, last):
                where = " / ".join(f.path)
                values = ", ".join(f"{k} = {show_value(v)}" for k, v in f.values.items())
                lines.append(
                    f"  fails: {to_text(f.node)}"
                    + (f"  [{where}]" if where else "")
                    + (f"  with {values}" if values else "")
                )
            return tuple(lines)

        return run

    def tracked_guard(self, action: Any, s: dict[str, Any]) -> Any:
        """``action``'s guard in ``s`` with each clause behind its tracking literal."""
        return self.enc.conj(
            z3.Implies(self.enc.track(n), c) for n, c in self.enc.guard_clauses(action, s)
        )

    def lemma(self, name: str, expr: Expr) -> None:
        """Assume the proved invariant ``expr`` in every later induction step."""
        self.ind.add_lemma(name, expr)

    def timed(self, prop: Property | None, fn: Callable[[], PropertyResult]) -> PropertyResult:
        """Run one check, recording its time and the property's traceability fields."""
        start = time.perf_counter()
        r = fn()
        from dataclasses import replace

        extra: dict[str, Any] = {"seconds": time.perf_counter() - start}
        if prop is not None:
            extra.update(hazards=prop.hazards, requirement=prop.requirement)
        return replace(r, **extra)
