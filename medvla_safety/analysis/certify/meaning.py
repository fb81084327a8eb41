"""What each property kind means, read from the spec, as SMT-LIB terms over a script's states.

The certificate checker's own reading (docs/prover.md, "Property kinds"), on which
:mod:`medvla_safety.analysis.certify.obligations` builds the proof obligations.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass

from medvla_safety.analysis.certify.smtlib import Script, Writer, conj, disj
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.spec.compiled import Property, Spec

__all__ = ["Meaning", "Neg", "Q", "Reader"]

# A property part at position i of a path: (span, Q(script, i), negation(script, i, core)).
Q = Callable[[Script, int], str]
Neg = Callable[[Script, int, Collection[str] | None], str]


@dataclass(frozen=True)
class Meaning:
    """A part's k-induction form: ``neg`` is the violation (only the ``core``'s parts).

    ``exact``: ``q`` is the part itself; otherwise ``q`` is weaker (implied by it), fit only as
    an induction hypothesis, and base cases check ``neg`` with every part.
    """

    span: int
    q: Q
    neg: Neg
    exact: bool = True


def at_state(lemma: Callable[[str], str]) -> Q:
    """The query that a lemma over one state holds at the script's state ``i``."""
    return lambda sc, i: lemma(sc.tag(i))


def negation(q: Q) -> Neg:
    """The violation of an exact query ``q`` (whatever the core)."""

    def neg(sc: Script, i: int, core: Collection[str] | None) -> str:
        return f"(not {q(sc, i)})"

    return neg


class Reader:
    """What each property kind means, read from the spec."""

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.w = Writer(spec)

    def lemma(self, prop: Property) -> Callable[[str], str] | None:
        """The state invariant a PROVED property contributes (None: not a state property)."""
        w, fns = self.w, self.spec.functions
        if prop.kind == "invariant" and prop.condition is not None:
            cond = prop.condition
            return lambda t: w.term(cond, t)
        if prop.kind == "action" and prop.function and prop.condition is not None:
            act, cond = fns[prop.function], prop.condition
            return lambda t: f"(=> {w.guard(act, t)} {w.term(cond, t)})"
        if prop.kind == "always_enabled" and prop.function:
            act = fns[prop.function]
            return lambda t: w.guard(act, t)
        if prop.kind == "latch" and prop.flag:
            others = [a for n, a in fns.items() if n not in prop.allowed]
            flag = prop.flag
            return lambda t: (
                f"(=> {w.var(t, flag)} {conj([f'(not {w.guard(a, t)})' for a in others])})"
            )
        return None

    def meaning(self, prop: Property, part: str) -> Meaning | None:
        """The k-induction form of one part of a property."""
        w, fns = self.w, self.spec.functions
        kind = prop.kind
        lemma = self.lemma(prop)
        state_kind = kind in ("invariant", "always_enabled") or (kind, part) == ("latch", "blocked")
        if state_kind and lemma is not None:
            q = at_state(lemma)
            if kind == "latch":
                flag = prop.flag or ""
                others = [a for n, a in fns.items() if n not in prop.allowed]

                def neg(sc: Script, i: int, core: Collection[str] | None) -> str:
                    t = sc.tag(i)
                    return f"(and {w.var(t, flag)} {disj([w.guard(a, t, core) for a in others])})"

                return Meaning(0, q, neg)
            return Meaning(0, q, negation(q))
        if kind == "action" and part == "main" and lemma is not None:
            act, cond = fns[prop.function or ""], prop.condition
            assert cond is not None
            if prop.during_execution:
                return Meaning(0, at_state(lemma), self._during_execution(prop), exact=False)
            return Meaning(
                0,
                at_state(lemma),
                lambda sc, i, core: (
                    f"(and {w.guard(act, sc.tag(i), core)} (not {w.term(cond, sc.tag(i))}))"
                ),
            )
        if kind == "latch" and part == "holds":
            flag, clearers = prop.flag or "", [f"operator:{c}" for c in prop.cleared_by]

            def holds(sc: Script, i: int) -> str:
                pre, post = sc.tag(i), sc.tag(i + 1)
                cleared = disj([w.taken(pre, c) for c in clearers])
                return f"(=> (and {w.var(pre, flag)} (not {cleared})) {w.var(post, flag)})"

            return Meaning(1, holds, negation(holds))
        if kind == "step" and part == "main":
            rel = prop.condition
            assert rel is not None

            def step(sc: Script, i: int) -> str:
                body = w.term(rel, sc.tag(i), sc.tag(i + 1))
                if prop.function is None:
                    return body
                return f"(=> {w.taken(sc.tag(i), prop.function)} {body})"

            return Meaning(1, step, negation(step))
        if kind == "terminates" and part in ("positive", "decreases"):
            terminal, measure = prop.condition, prop.measure
            assert terminal is not None and measure is not None
            if part == "positive":

                def positive(sc: Script, i: int) -> str:
                    t = sc.tag(i)
                    return f"(=> (not {w.term(terminal, t)}) (>= {w.term(measure, t)} 1))"

                return Meaning(0, positive, negation(positive))
            operators = [a.label for a in self.spec.operator.values()]

            def decreases(sc: Script, i: int) -> str:
                pre, post = sc.tag(i), sc.tag(i + 1)
                by_operator = disj([w.taken(pre, lbl) for lbl in operators])
                return (
                    f"(=> (and (not {w.term(terminal, pre)}) (not {by_operator})) "
                    f"(or {w.term(terminal, post)} "
                    f"(< {w.term(measure, post)} {w.term(measure, pre)})))"
                )

            return Meaning(1, decreases, negation(decreases))
        if kind == "well-formed" and prop.id == "wf:effects-in-domain":
            return Meaning(0, self._effects_in_domain, negation(self._effects_in_domain))
        return None

    def _during_execution(self, prop: Property) -> Neg:
        """The violation of an action property proved for the function's whole execution.

        The guard holds in the decision state and the condition fails at some instant of the
        execution window (the spec's ``time:`` section), each window part kept only when the
        core names it.
        """
        w, act, cond = self.w, self.spec.functions[prop.function or ""], prop.condition
        assert cond is not None

        def neg(sc: Script, i: int, core: Collection[str] | None) -> str:
            t = sc.tag(i)
            at, decls, parts = w.execution(act.name, t)
            sc.lines += decls
            window = [c for n, c in parts if n is None or core is None or n in core]
            return f"(and {w.guard(act, t, core)} {conj(window)} (not {w.term(cond, at)}))"

        return neg

    def _effects_in_domain(self, sc: Script, i: int) -> str:
        w, t = self.w, sc.tag(i)
        conds = []
        for action in self.spec.actions:
            obligations = []
            for e in action.effects:
                v = self.spec.variables[e.var]
                if v.type.kind not in (Kind.INT, Kind.REAL) or v.lo is None or v.hi is None:
                    continue
                # as the variable's sort: `between: [0, 1]` on a real compares Reals (cvc5
                # refused an ite whose branches mixed 0 and 0.0)
                values = [w.term_as(x, v.type, t) for x in e.exprs]
                if e.kind in ("set", "one_of"):
                    obligations += [w.in_domain(v, x) or "true" for x in values]
                elif e.kind == "between":
                    lo, hi = values
                    dlo, dhi = w.literal(v.lo, v.type), w.literal(v.hi, v.type)
                    obligations.append(
                        f"(and (<= {lo} {hi}) (<= (ite (>= {lo} {dlo}) {lo} {dlo}) "
                        f"(ite (<= {hi} {dhi}) {hi} {dhi})))"
                    )
            if obligations:
                conds.append(f"(=> {w.guard(action, t)} {conj(obligations)})")
        return conj(conds)
