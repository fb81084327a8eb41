"""The proof obligations of a certificate, as SMT-LIB 2 scripts, from the checker's own reading.

For every PROVED verdict the certificate says how each part was proved (k-induction at some
k with an unsat core, an inductive invariant, a witness of some depth). The checker reads the
property's meaning from the spec itself (docs/prover.md, "Property kinds") and writes the
obligations that together imply it:

- **k-induction** at k: the *base* — no path of 0…k steps from an initial state violates
  the property — and the *step* — k consecutive states (steps) that satisfy it, the lemmas
  named in the core and only the spec parts named in the core, cannot be followed by a
  violation. Lemmas must be PROVED properties whose own proofs do not depend on this one.
- **invariant** I, in the spec's expression language (parsed and type-checked against the
  spec, then written as SMT-LIB by the checker's own writer): *initiation* (initial states
  satisfy I), *consecution* (a step from a state satisfying I and the core's lemmas ends in
  one satisfying I) and the *property* obligation (I implies the property).
- **witness** at depth d: a path of d steps from an initial state reaching the goal exists.
- **sat**: a state exists (``wf:assumptions-consistent``, satisfiable guards).

Every ``unsat`` obligation that holds rules out a counterexample; every ``sat`` one exhibits
a witness.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Literal

from medvla_safety.analysis.certify.meaning import Meaning, Reader
from medvla_safety.analysis.certify.smtlib import Script, conj, disj
from medvla_safety.analysis.prove.certificate import (
    Certificate,
    CertifiedProperty,
    ProofPart,
    invariant_expr,
)
from medvla_safety.runtime.expr.check import state_vars
from medvla_safety.runtime.spec.compiled import Property, Spec

RESET_CHECK = "wf:reset-keeps-invariants"
"""The prover's check of the state after a reset (:mod:`medvla_safety.analysis.prove.reset`)."""
WORLD_MOVED_CHECK = "wf:world-moved-keeps-invariants"
"""The prover's check of a step in which nothing executes
(:mod:`medvla_safety.analysis.prove.world_moved`)."""

__all__ = ["Obligation", "Plan", "plan"]

Expect = Literal["sat", "unsat"]


@dataclass(frozen=True)
class Obligation:
    """One SMT-LIB query and the answer that discharges it."""

    property_id: str
    part: str
    role: str
    expect: Expect
    script: str

    @property
    def id(self) -> str:
        """``property/part/role``."""
        return f"{self.property_id}/{self.part}/{self.role}"


@dataclass(frozen=True)
class Plan:
    """The obligations of a certificate, and the PROVED parts that could not be written out."""

    obligations: tuple[Obligation, ...]
    untrusted: tuple[str, ...]


class _Planner:
    def __init__(self, spec: Spec, cert: Certificate) -> None:
        self.spec = spec
        self.cert = cert
        self.reader = Reader(spec)
        self.w = self.reader.w
        self.props: dict[str, Property] = {p.id: p for p in spec.properties}
        for wf in ("wf:assumptions-consistent", "wf:init-satisfiable", "wf:effects-in-domain"):
            self.props[wf] = Property(id=wf, kind="well-formed")
        self.props["wf:steps-complete"] = Property(id="wf:steps-complete", kind="well-formed")
        for wf in (RESET_CHECK, WORLD_MOVED_CHECK):
            self.props[wf] = Property(id=wf, kind="well-formed")
        self.certified = {p.id: p for p in cert.properties}
        self.out: list[Obligation] = []
        self.untrusted: list[str] = []

    # ---- lemmas ---------------------------------------------------------------------------
    def lemma_deps(self, pid: str) -> set[str]:
        cp = self.certified.get(pid)
        if cp is None:
            return set()
        return {c[len("lemma:") :] for h in cp.parts for c in h.core if c.startswith("lemma:")}

    def lemma_problem(self, pid: str, core: Collection[str]) -> str | None:
        """Why the lemmas in ``core`` may not be used by ``pid`` (None: they may)."""
        for c in core:
            if not c.startswith("lemma:"):
                continue
            name = c[len("lemma:") :]
            lp = self.certified.get(name)
            prop = self.props.get(name)
            if lp is None or lp.verdict != "PROVED" or prop is None:
                return f"lemma {name!r} is not a PROVED property of this spec"
            if self.reader.lemma(prop) is None:
                return f"lemma {name!r} is not a state property"
            seen, todo = set(), [name]
            while todo:
                cur = todo.pop()
                if cur == pid:
                    return f"lemma {name!r} depends on {pid!r} (circular proof)"
                if cur in seen:
                    continue
                seen.add(cur)
                todo.extend(self.lemma_deps(cur))
        return None

    def assert_lemmas(self, sc: Script, core: Collection[str], n: int) -> None:
        for c in sorted(core):
            if c.startswith("lemma:"):
                lemma = self.reader.lemma(self.props[c[len("lemma:") :]])
                assert lemma is not None
                sc.each(n, lemma)

    # ---- obligations ----------------------------------------------------------------------
    def add(self, pid: str, part: str, role: str, expect: Expect, sc: Script) -> None:
        self.out.append(Obligation(pid, part, role, expect, sc.text()))

    def distinct(self, sc: Script, k: int) -> None:
        """Simple-path constraints of a step at depth k: states s_0 … s_k pairwise different.

        The checker's own rule, not the prover's: a shortest path to a violation repeats no
        state up to the one where the property fails (a state property) or from which the
        violating step leaves (a step property); the state after that step, s_(k+1), is left
        free, since the step may return to a state seen before or leave the state unchanged.
        """
        names = list(self.spec.variables)
        for i in range(k + 1):
            for j in range(i + 1, k + 1):
                same = conj(
                    [f"(= {self.w.var(sc.tag(i), x)} {self.w.var(sc.tag(j), x)})" for x in names]
                )
                sc.add(f"(not {same})")

    def k_induction(self, pid: str, h: ProofPart, m: Meaning) -> None:
        k = h.k if h.k is not None else -1
        if k < 0:
            self.untrusted.append(f"{pid}/{h.name}: k-induction without k")
            return
        for j in range(k + 1):
            sc = Script(self.w)
            sc.states(j + 1 + m.span, init=True)
            sc.add(f"(not {m.q(sc, j)})" if m.exact else m.neg(sc, j, None))
            self.add(pid, h.name, f"base {j}", "unsat", sc)
        sc = Script(self.w, keep=set(h.core))
        n = k + 1 + m.span
        sc.states(n, init=False)
        self.assert_lemmas(sc, h.core, n)
        if h.simple_path:
            self.distinct(sc, k)
        for i in range(k):
            sc.add(m.q(sc, i))
        sc.add(m.neg(sc, k, h.core))
        self.add(pid, h.name, f"step k={k}", "unsat", sc)

    def invariant(self, pid: str, h: ProofPart, m: Meaning) -> None:
        if h.invariant is None:
            self.untrusted.append(f"{pid}/{h.name}: an invariant proof without an invariant")
            return
        # parsed with the language's closed grammar and typed against this spec; the SMT-LIB
        # is written from the typed AST (never the certificate's text), or CertificateError
        expr = invariant_expr(h.invariant, self.spec)

        def inv(sc: Script, i: int) -> str:
            return self.w.term(expr, sc.tag(i))

        sc = Script(self.w)
        sc.states(1, init=True)
        sc.add(f"(not {inv(sc, 0)})")
        self.add(pid, h.name, "initiation", "unsat", sc)
        sc = Script(self.w, keep=set(h.core))
        sc.states(2, init=False)
        self.assert_lemmas(sc, h.core, 2)
        sc.add(inv(sc, 0))
        sc.add(f"(not {inv(sc, 1)})")
        self.add(pid, h.name, "consecution", "unsat", sc)
        sc = Script(self.w, keep=set(h.core))
        sc.states(1 + m.span, init=False)  # a step property: I and one step imply it
        self.assert_lemmas(sc, h.core, 1 + m.span)
        sc.add(inv(sc, 0))
        sc.add(m.neg(sc, 0, h.core))
        self.add(pid, h.name, "property", "unsat", sc)

    def witness(self, pid: str, h: ProofPart, goal: Callable[[str], str]) -> None:
        if h.depth is None:
            self.untrusted.append(f"{pid}/{h.name}: a witness without a depth")
            return
        sc = Script(self.w)
        sc.states(h.depth + 1, init=True)
        sc.add(goal(sc.tag(h.depth)))
        self.add(pid, h.name, f"witness depth {h.depth}", "sat", sc)

    def part(self, prop: Property, h: ProofPart) -> None:
        pid = prop.id
        problem = self.lemma_problem(pid, h.core)
        if problem is not None:
            self.untrusted.append(f"{pid}/{h.name}: {problem}")
            return
        w = self.w
        if h.method in ("k-induction", "invariant"):
            m = self.reader.meaning(prop, h.name)
            if m is None:
                self.untrusted.append(f"{pid}/{h.name}: no {h.method} reading of this part")
            elif h.method == "k-induction":
                self.k_induction(pid, h, m)
            else:
                self.invariant(pid, h, m)
            return
        if h.method == "witness":
            if prop.kind == "live" and h.name.startswith("witness:"):
                act = self.spec.functions.get(h.name[len("witness:") :])
                if act is not None and act.name in prop.functions:
                    self.witness(pid, h, functools.partial(w.guard, act))
                    return
            if prop.kind == "reachable" and prop.condition is not None:
                goal = prop.condition
                self.witness(pid, h, lambda t: w.term(goal, t))
                return
            if pid == "wf:init-satisfiable":
                self.witness(pid, h, lambda t: "true")
                return
        if h.method == "sat":
            sc = Script(w)
            sc.states(1, init=False)
            if prop.kind == "live" and h.name.startswith("satisfiable:"):
                act = self.spec.functions.get(h.name[len("satisfiable:") :])
                if act is not None and act.name in prop.functions:
                    sc.add(w.guard(act, sc.tag(0)))
                    self.add(pid, h.name, "satisfiable", "sat", sc)
                    return
            if pid == "wf:assumptions-consistent":
                self.add(pid, h.name, "a state exists", "sat", sc)
                return
        if h.method == "init" and prop.kind == "terminates" and prop.within is not None:
            assert prop.measure is not None
            sc = Script(w)
            sc.states(1, init=True)
            sc.add(f"(> {w.term(prop.measure, sc.tag(0))} {prop.within})")
            self.add(pid, h.name, "initial measure", "unsat", sc)
            return
        if h.method == "recovery" and prop.kind == "recovery":
            self.recovery(prop, h)
            return
        if h.method == "steps-complete" and pid == "wf:steps-complete":
            self.steps_complete(pid, h)
            return
        if h.method in ("reset", "reset-keeps-state") and pid == RESET_CHECK:
            self.after_reset(pid, h)
            return
        if h.method in ("world-moved", "nothing-moves") and pid == WORLD_MOVED_CHECK:
            self.nothing_executed(pid, h)
            return
        self.untrusted.append(f"{pid}/{h.name}: no reading of method {h.method!r}")

    def recovery(self, prop: Property, h: ProofPart) -> None:
        """No state satisfying ``when`` (and the core's lemmas) lacks a run restoring readiness.

        The run is k steps of the function (``within``), each a whole step of the model with
        the environment and the nondeterministic effects under the quantifier: ``exists``
        states and actions of a run that takes the function at each step and ends where
        ``restores`` holds.
        """
        w, k = self.w, prop.within or 1
        assert prop.function is not None and prop.condition and prop.restores is not None
        if h.depth != k:
            self.untrusted.append(f"{prop.id}/{h.name}: depth {h.depth} is not within={k}")
            return
        sc = Script(w)
        sc.lines += w.declare("s0", with_action=False)
        sc.assert_named(w.state_facts("s0"))
        self.assert_lemmas(sc, h.core, 1)
        sc.add(w.term(prop.condition, "s0"))
        bound: list[str] = []
        steps: list[str] = []
        options = [w.term(prop.restores, "s0")]
        for i in range(k):
            pre, mid, post = f"s{i}", f"m{i}", f"s{i + 1}"
            bound.append(f"({w.act(pre)} |Action|)")
            for tag in (mid, post):
                bound += [
                    f"({w.var(tag, n)} {w.sort(v.type)})" for n, v in self.spec.variables.items()
                ]
            steps.append(w.taken(pre, prop.function))
            steps += [text for _, text in w.step(pre, mid, post)]
            options.append(conj([*steps, w.term(prop.restores, post)]))
        sc.add(f"(not (exists ({' '.join(bound)}) {disj(options)}))")
        self.add(prop.id, h.name, f"recovery within {k}", "unsat", sc)

    def proved_state_lemmas(self) -> list[Callable[[str], str]]:
        """The state property of every PROVED property of the certificate (its lemma)."""
        return [
            fn
            for p in self.spec.properties
            if (cp := self.certified.get(p.id)) is not None and cp.verdict == "PROVED"
            for fn in [self.reader.lemma(p)]
            if fn is not None
        ]

    def kept_across(self, pre: str, post: str, stepped: bool) -> list[str]:
        """What every PROVED safety property says of a step ``pre`` → ``post``.

        The state properties (lemmas) in ``post``; each latch's flag stays set unless a
        ``cleared_by`` operator action was taken; each ``step`` relation holds (one naming a
        ``function``: when that function was taken). ``stepped`` False: nothing executed (no
        action was taken, so a relation of one function's steps says nothing).
        """
        w = self.w
        holds = [fn(post) for fn in self.proved_state_lemmas()]
        for p in self.spec.properties:
            cp = self.certified.get(p.id)
            if cp is None or cp.verdict != "PROVED":
                continue
            if p.kind == "latch" and p.flag:
                clear = [w.taken(pre, f"operator:{c}") for c in p.cleared_by] if stepped else []
                guard = (
                    w.var(pre, p.flag)
                    if not clear
                    else f"(and {w.var(pre, p.flag)} (not {disj(clear)}))"
                )
                holds.append(f"(=> {guard} {w.var(post, p.flag)})")
            elif p.kind == "step" and p.condition is not None:
                rel = w.term(p.condition, pre, post)
                if p.function is None:
                    holds.append(rel)
                elif stepped:
                    holds.append(f"(=> {w.taken(pre, p.function)} {rel})")
        return holds

    def one_step_from_lemmas(self, h: ProofPart) -> Script:
        """A script over ``s0`` (with its action), ``m0`` and ``s1``, for one step's obligation.

        ``s0`` satisfies the facts and the core's lemmas; what relates ``s1`` to ``s0`` is the
        caller's to assert.
        """
        w = self.w
        sc = Script(w, keep=set(h.core))
        sc.lines += w.declare("s0", with_action=True)
        sc.lines += w.declare("m0", with_action=False)
        sc.lines += w.declare("s1", with_action=False)
        sc.assert_named(w.state_facts("s0"))
        self.assert_lemmas(sc, h.core, 1)
        return sc

    def nothing_executed(self, pid: str, h: ProofPart) -> None:
        """Every PROVED safety property survives a step in which no function executes.

        From ``s0`` satisfying the facts and the core's lemmas, such a step gives ``s1``: the
        controlled values of ``s0``, the transition rules from ``s0`` itself (no effect:
        ``mid`` is ``s0``), the facts. Method ``nothing-moves``: one obligation, that ``s1``
        cannot differ from ``s0`` (the run stays in a reachable state). Method
        ``world-moved``: two, that no PROVED safety property fails across that step
        (*nothing executed*) nor across one whole step of the model (*steps keep them*,
        :meth:`kept_across`): the proved properties are then an inductive invariant of the
        model with such steps added.
        """
        w = self.w
        if not self.kept_across("s0", "s1", stepped=False):
            return

        def moved() -> Script:
            sc = Script(w, keep=set(h.core))
            sc.lines += w.declare("s0", with_action=False)
            sc.lines += w.declare("s1", with_action=False)
            sc.assert_named(w.state_facts("s0"))
            self.assert_lemmas(sc, h.core, 1)
            sc.assert_named(w.environment("s0", "s1"))
            sc.assert_named(w.state_facts("s1"))
            return sc

        sc = moved()
        if h.method == "nothing-moves":  # the state stays as it is: the run stays reachable
            same = [f"(= {w.var('s0', n)} {w.var('s1', n)})" for n in self.spec.variables]
            sc.add(f"(not {conj(same)})")
            self.add(pid, h.name, "nothing moves", "unsat", sc)
            return
        sc.add(f"(not {conj(self.kept_across('s0', 's1', stepped=False))})")
        self.add(pid, h.name, "nothing executed", "unsat", sc)
        self.steps_keep_them(pid, h)

    def steps_keep_them(self, pid: str, h: ProofPart) -> None:
        """No step of the model from a state of the core's lemmas breaks a PROVED property.

        *steps keep them*: the proved properties are an inductive invariant of the model, so
        a run that enters them anywhere (after a re-ask or a reset, reachable or not) stays
        in them (:meth:`kept_across`).
        """
        held = self.kept_across("s0", "s1", stepped=True)
        if not held:
            return
        sc = self.one_step_from_lemmas(h)
        sc.assert_named(self.w.step("s0", "m0", "s1"))
        sc.add(f"(not {conj(held)})")
        self.add(pid, h.name, "steps keep them", "unsat", sc)

    def after_reset(self, pid: str, h: ProofPart) -> None:
        """Every PROVED state property holds in the first state after a reset, and after it.

        *after reset*: ``s0`` satisfies the facts and the core's lemmas; the spec's reset
        action (``task.reset``; none: no effect) gives the controlled variables of ``s1``
        (through ``m0``); ``s1`` satisfies the facts and nothing else (no transition rule is
        judged after a reset): that some PROVED state property fails in ``s1`` must be
        unsatisfiable. *steps keep them* (:meth:`steps_keep_them`): such an ``s1`` need not be
        reachable, so the proved properties must be inductive too. Method
        ``reset-keeps-state``: one obligation instead, that ``s1`` cannot differ from ``s0``
        (the run stays in a reachable state).
        """
        w = self.w
        reset = self.spec.task.reset
        action = None if reset is None else self.spec.operator[reset]

        def reset_step() -> Script:
            sc = self.one_step_from_lemmas(h)
            after = "s0"
            if action is not None:
                sc.add(w.taken("s0", action.label))
                sc.assert_named(w.effects("s0", "m0"))
                after = "m0"
            for n, v in self.spec.variables.items():
                if v.kind == "controlled":
                    sc.add(f"(= {w.var('s1', n)} {w.var(after, n)})")
            sc.assert_named(w.state_facts("s1"))
            return sc

        if h.method == "reset-keeps-state":  # the run stays in the reachable state it was in
            sc = reset_step()
            same = [f"(= {w.var('s0', n)} {w.var('s1', n)})" for n in self.spec.variables]
            sc.add(f"(not {conj(same)})")
            self.add(pid, h.name, "reset keeps the state", "unsat", sc)
            return
        lemmas = self.proved_state_lemmas()
        if lemmas:
            sc = reset_step()
            sc.add(f"(not {conj([fn('s1') for fn in lemmas])})")
            self.add(pid, h.name, "after reset", "unsat", sc)
        self.steps_keep_them(pid, h)

    def steps_complete(self, pid: str, h: ProofPart) -> None:
        """From every state, every enabled action has a next state the environment allows.

        ``exists s1: C1 and C2`` is ``(exists p1: C1) and (exists p2: C2)`` when C1 and C2
        read disjoint parts p1, p2 of the next state, so each independent group of next-state
        variables is one obligation (smaller quantifiers for cvc5).
        """
        w = self.w
        post: list[tuple[set[str], str]] = []
        for n, v in self.spec.variables.items():
            if v.kind == "controlled":
                post.append(({n}, f"(= {w.var('s1', n)} {w.var('m0', n)})"))
            d = w.in_domain(v, w.var("s1", n))
            if d is not None:
                post.append(({n}, d))
        for rule in self.spec.environment:
            if rule.transition:
                reads = {n for n, nxt in state_vars(rule.expr) if nxt}
                post.append((reads, w.term(rule.expr, "m0", "s1")))
        for a in self.spec.assumptions:
            post.append(({n for n, _ in state_vars(a.expr)}, w.term(a.expr, "s1")))
        group = {n: n for n in self.spec.variables}

        def root(n: str) -> str:
            while group[n] != n:
                n = group[n]
            return n

        for names, _ in post:
            first, *rest = sorted(names) or [""]
            for other in rest:
                group[root(other)] = root(first)
        groups: dict[str, tuple[list[str], list[str]]] = {}
        for n in self.spec.variables:
            groups.setdefault(root(n), ([], []))[0].append(n)
        for names, text in post:
            if names:
                groups[root(sorted(names)[0])][1].append(text)
        for members, constraints in groups.values():
            if not constraints:
                continue
            sc = Script(w)
            sc.lines += w.declare("s0", with_action=True) + w.declare("m0", with_action=False)
            sc.assert_named(w.state_facts("s0"))
            self.assert_lemmas(sc, h.core, 1)
            sc.assert_named(w.guards("s0"))
            sc.assert_named(w.effects("s0", "m0"))
            bound = " ".join(
                f"({w.var('s1', n)} {w.sort(self.spec.variables[n].type)})" for n in members
            )
            sc.add(f"(not (exists ({bound}) {conj(constraints)}))")
            self.add(pid, h.name, f"no blocked step: {', '.join(members)}", "unsat", sc)

    def run(self) -> Plan:
        for cp in self.cert.properties:
            if cp.verdict != "PROVED":
                continue
            prop = self.props.get(cp.id)
            if prop is None:
                self.untrusted.append(f"{cp.id}: not a property of this spec")
                continue
            self.property(prop, cp)
        return Plan(tuple(self.out), tuple(self.untrusted))

    def property(self, prop: Property, cp: CertifiedProperty) -> None:
        if not cp.parts:
            self.untrusted.append(f"{cp.id}: the certificate says PROVED but not how")
            return
        expected = _expected_parts(prop, self.spec)
        names = [h.name for h in cp.parts]
        if expected is not None and sorted(names) != sorted(expected):
            self.untrusted.append(
                f"{cp.id}: parts {sorted(names)} do not cover the property ({sorted(expected)})"
            )
            return
        for h in cp.parts:
            self.part(prop, h)


def _expected_parts(prop: Property, spec: Spec) -> list[str] | None:
    """The parts whose proofs together prove the property (None: one part, ``main``)."""
    if prop.kind == "latch":
        return ["blocked", "holds"]
    if prop.kind == "terminates":
        return ["positive", "decreases"] + (["bound"] if prop.within is not None else [])
    if prop.kind == "live":
        return [f"{p}:{f}" for f in prop.functions for p in ("satisfiable", "witness")]
    if prop.kind == "reachable":
        return ["witness"]
    return ["main"]


def plan(spec: Spec, cert: Certificate) -> Plan:
    """Every obligation of ``cert``'s PROVED verdicts about ``spec``.

    Args:
        spec: The spec the certificate is for (its hash is checked by the caller).
        cert: The certificate.

    Returns:
        The obligations, and the PROVED parts the checker could not write out (untrusted).

    Raises:
        CertificateError: When an invariant in the certificate does not parse or type-check
            (the certificate is refused, not partly trusted).
    """
    return _Planner(spec, cert).run()
