"""Is a changed spec the same transition system? Equivalence proofs for mutation analysis.

Two specs with the same variables and actions are *equivalent on the reachable states* when

- their initial states are the same (domains, assumptions and initial conditions), and
- from every state that satisfies the original's domains, assumptions and proved invariants
  (``lemmas``: they hold in every state the original reaches), each action has the same
  guard and the same successors — ``exists m: effects(s, m) and environment(m, s') and
  facts(s')``, the intermediate state ``m`` eliminated.

By induction the two then reach the same states by the same steps, so every property has the
same truth value for both: a mutant proved equivalent cannot be killed, and is no weakness of
the properties. Each claim is one Z3 query whose ``unsat`` answer proves it; ``sat`` gives a
state where the two differ, ``unknown`` proves nothing (the mutant is then *not* proved
equivalent).

*On floats* (``floats=True``): every gate-visible real of the states compared is a float or
an int, as the gate's inputs are. This relaxes "is a float" to "is a multiple of 2^-1074"
(every float and int is one), so ``exposure >= 0.35`` and ``exposure > 0.35`` are proved the
same on every float (0.35 is not a multiple of 2^-1074), while ``abs(e) <= 7.5`` and
``abs(e) < 7.5`` are not (7.5 is a float).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.encoding import Encoding
from medvla_safety.analysis.prove.results import plain_value
from medvla_safety.analysis.prove.solver import SolverOptions, make_solver
from medvla_safety.runtime.expr.nodes import Expr, Kind
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.spec.compiled import Function, Spec

__all__ = ["EquivalenceChecker", "EquivalenceProof", "EquivalenceQuery", "equivalence"]

Answer = Literal["equivalent", "different", "unknown"]
FLOAT_GRID = 2**1074
"""Every float (and every int) is an integer multiple of 2^-1074."""


@dataclass(frozen=True)
class EquivalenceQuery:
    """One query of an equivalence proof: ``exists ...: claim`` and Z3's answer."""

    claim: str
    answer: str
    smt2_sha256: str = ""

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {"claim": self.claim, "answer": self.answer, "smt2_sha256": self.smt2_sha256}


@dataclass(frozen=True)
class EquivalenceProof:
    """The outcome of an equivalence check, with the queries that decided it.

    Attributes:
        verdict: ``equivalent`` (every query unsat), ``different`` (a query sat: ``witness``
            is a state where the two differ) or ``unknown`` (not proved equivalent).
        over: ``rationals`` or ``floats`` (gate-visible reals restricted to floats/ints).
        lemmas: The original's proved invariants the states were restricted to.
        queries: Every query asked, in order, with its answer.
        witness: A state where the specs differ, and the part that differs.
    """

    verdict: Answer
    over: str
    lemmas: tuple[str, ...] = ()
    queries: tuple[EquivalenceQuery, ...] = ()
    witness: dict[str, Any] | None = None
    seed: int = 0
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form (``mutation.json``'s ``equivalence``)."""
        return {
            "verdict": self.verdict,
            "over": self.over,
            "method": "transition-system equivalence on the reachable states (Z3)",
            "lemmas": list(self.lemmas),
            "queries": [q.to_json() for q in self.queries],
            "witness": self.witness,
            "seed": self.seed,
            "seconds": round(self.seconds, 4),
            "relation": self.extra.get("relation", "equal"),
        }

    def summary(self) -> str:
        """One line for people."""
        n = len(self.queries)
        if self.verdict == "equivalent":
            return f"proved equivalent over the {self.over} ({n} queries unsat)"
        if self.verdict == "different":
            assert self.witness is not None
            return f"differs over the {self.over}: {self.witness.get('part', '?')}"
        return f"equivalence undecided over the {self.over}"


def _t(e: Expr) -> str:
    return to_text(e, expand=True, constants_as_values=True)


def _world(spec: Spec) -> tuple[Any, ...]:
    """What every action's successors share: the rules, assumptions and domains, as text."""
    rules = [(r.id, _t(r.expr)) for r in spec.environment]
    facts = [_t(a.expr) for a in spec.assumptions]
    domains = [(n, v.lo, v.hi) for n, v in spec.variables.items()]
    return rules, facts, domains


def _texts(spec: Spec, action: Function, world: tuple[Any, ...] | None = None) -> tuple[str, str]:
    """(guard text, successor text) of ``action``, constants and definitions written out.

    ``world`` is :func:`_world` of ``spec`` when the caller has it already.
    """
    rules, facts, domains = world if world is not None else _world(spec)
    guard = _t(action.guard)
    effects = [(e.var, e.kind, tuple(_t(x) for x in e.exprs)) for e in action.effects]
    return guard, repr((sorted(effects), rules, facts, domains))


def equivalence(
    original: Spec,
    mutant: Spec,
    lemmas: Sequence[tuple[str, Expr]] = (),
    *,
    floats: bool = False,
    options: SolverOptions | None = None,
) -> EquivalenceProof:
    """Prove (or refute) that ``mutant`` is the same transition system as ``original``.

    Args:
        original: The spec whose lemmas are given.
        mutant: A spec with the same variables and actions.
        lemmas: ``(name, expr)`` state invariants PROVED for ``original``.
        floats: Compare only states whose gate-visible reals are floats or ints.
        options: Seed and per-query timeout.
    """
    return EquivalenceChecker(original, lemmas, options).check(mutant, floats=floats)


class EquivalenceChecker:
    """Equivalence checks of many specs against one original (its terms built once).

    Args:
        original: The spec whose lemmas are given.
        lemmas: ``(name, expr)`` state invariants PROVED for ``original``.
        options: Seed and per-query timeout.
    """

    def __init__(
        self,
        original: Spec,
        lemmas: Sequence[tuple[str, Expr]] = (),
        options: SolverOptions | None = None,
    ) -> None:
        self.original = original
        self.options = options or SolverOptions(timeout_ms=5000)
        self.names = tuple(n for n, _ in lemmas)
        self.eo = eo = Encoding(original)
        self.s, self.post = eo.vars("q0"), eo.vars("q1")
        self.base = [c for _, c in eo.state_facts(self.s)] + [eo.term(e, self.s) for _, e in lemmas]
        self.init_o = eo.conj(
            [c for _, c in eo.state_facts(self.s)] + [c for _, c in eo.init(self.s)]
        )
        world = _world(original)
        self.texts = {a.label: _texts(original, a, world) for a in original.actions}
        self.guards = {a.label: eo.guard(a, self.s) for a in original.actions}
        self._successors: dict[str, Any] = {}
        self._grids: dict[str, list[Any]] = {}
        self._last: tuple[Spec, Encoding, tuple[Any, ...]] | None = None

    def grid(self, tag: str) -> list[Any]:
        """Every gate-visible real of the state ``tag`` is a multiple of 2^-1074."""
        if tag not in self._grids:
            state, out = self.eo.vars(tag), []
            for n, v in self.original.variables.items():
                if v.type.kind is Kind.REAL and v.kind != "hidden":
                    k = z3.Int(f"grid|{n}|{tag}", self.eo.ctx)
                    out.append(state[n] * z3.RealVal(FLOAT_GRID, self.eo.ctx) == z3.ToReal(k))
            self._grids[tag] = out
        return self._grids[tag]

    def successors(self, action: Function) -> Any:
        """The original's successor relation of ``action`` (built once)."""
        if action.label not in self._successors:
            self._successors[action.label] = _successors(
                self.eo, action, self.s, self.post, self.options.timeout_ms
            )
        return self._successors[action.label]

    def check(
        self, mutant: Spec, *, floats: bool = False, included: bool = False
    ) -> EquivalenceProof:
        """Prove (or refute) that ``mutant`` is the same transition system as the original.

        With ``included``, prove only that every behaviour of ``mutant`` is one of the
        original's (its initial states, enabled actions and successors are the original's,
        from every state it reaches): then every property that speaks of all reachable
        states or steps, and reads no guard the mutant changed, holds for it too.
        """
        original, options, eo, s, post = (
            self.original,
            self.options,
            self.eo,
            self.s,
            self.post,
        )
        start = time.perf_counter()
        over = "floats" if floats else "rationals"
        if [a.label for a in original.actions] != [a.label for a in mutant.actions] or list(
            original.variables
        ) != list(mutant.variables):
            return EquivalenceProof(
                "different",
                over,
                self.names,
                witness={"part": "the variables or actions differ"},
                seed=options.seed,
            )
        if self._last is None or self._last[0] is not mutant:
            # the checks of one mutant (over the rationals, on floats, inclusion) share it
            self._last = (mutant, Encoding(mutant, like=eo), _world(mutant))
        em, world = self._last[1], self._last[2]
        queries: list[EquivalenceQuery] = []
        base = [*self.base, *(self.grid("q0") if floats else [])]
        witness: dict[str, Any] | None = None

        def ask(claim: str, extra: Iterable[Any], states: Sequence[str]) -> str:
            nonlocal witness
            solver = make_solver(options, eo.ctx)
            solver.add(*extra)
            res = solver.check()
            digest = hashlib.sha256(solver.to_smt2().encode()).hexdigest()
            answer = "unsat" if res == z3.unsat else "sat" if res == z3.sat else "unknown"
            queries.append(EquivalenceQuery(claim, answer, digest))
            if res == z3.sat:
                model = solver.model()
                witness = {
                    "part": claim,
                    **{
                        tag: {
                            n: plain_value(eo.value(model, eo.vars(tag)[n], v))
                            for n, v in original.variables.items()
                        }
                        for tag in states
                    },
                }
            return answer

        def done(verdict: Answer) -> EquivalenceProof:
            return EquivalenceProof(
                verdict,
                over,
                self.names,
                tuple(queries),
                witness,
                options.seed,
                time.perf_counter() - start,
                {"relation": "included"} if included else {},
            )

        # initial states
        def differ(o: Any, m: Any) -> Any:
            return z3.And(m, z3.Not(o)) if included else o != m

        init_m = em.conj([c for _, c in em.state_facts(s)] + [c for _, c in em.init(s)])
        init_extra = [differ(self.init_o, init_m), *(self.grid("q0") if floats else [])]
        init_claim = (
            "the mutant has an initial state the original has not"
            if included
            else "the initial states differ"
        )
        if ask(init_claim, init_extra, ["q0"]) != "unsat":
            return done("different" if queries[-1].answer == "sat" else "unknown")
        for a_o in original.actions:
            a_m = next(a for a in mutant.actions if a.label == a_o.label)
            g_text_o, succ_o = self.texts[a_o.label]
            g_text_m, succ_m = _texts(mutant, a_m, world)
            g_o = self.guards[a_o.label]
            g_m = em.guard(a_m, s)
            if g_text_o != g_text_m:
                claim = f"{a_o.label}'s guard differs in a reachable state"
                if included:
                    claim = f"{a_o.label}'s guard allows a reachable state the original's does not"
                answer = ask(claim, [*base, differ(g_o, g_m)], ["q0"])
                if answer != "unsat":
                    return done("different" if answer == "sat" else "unknown")
            if succ_o != succ_m:
                claim = (
                    f"{a_o.label}'s successors differ from a reachable state where it is enabled"
                )
                if included:
                    claim = f"{a_o.label} has a successor the original's has not"
                s_o = self.successors(a_o)
                s_m = _successors(em, a_m, s, post, options.timeout_ms)
                extra = [
                    *base,
                    g_m if included else g_o,
                    differ(s_o, s_m),
                    *(self.grid("q1") if floats else []),
                ]
                answer = ask(claim, extra, ["q0", "q1"])
                if answer != "unsat":
                    return done("different" if answer == "sat" else "unknown")
        return done("equivalent")


def _successors(
    enc: Encoding, action: Function, pre: dict[str, Any], post: dict[str, Any], timeout_ms: int
) -> Any:
    """``exists m: effects(pre, m) and environment(m, post) and facts(post)`` for ``action``."""
    from medvla_safety.analysis.prove.recovery import eliminate

    free, body = enc.successor(action, pre, enc.vars(f"qm|{id(enc)}"), post)
    if not free:
        return body
    return eliminate(enc, z3.Exists(free, body), timeout_ms, ("qe", "qe2", "qe_rec"))
