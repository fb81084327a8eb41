"""The spec's transition system written as SMT-LIB 2 text, from the documented semantics.

This is the checker's own reading of the spec (docs/prover.md, "The model"), written
independently of the prover's Z3 encoding: it shares only the spec's typed AST.

A step from decision state ``s`` takes an action whose guard holds in ``s``; its effects give
an intermediate state ``m`` (a ``set`` effect computes the value, ``any`` picks one in the
domain, ``between``/``one_of`` pick within their bounds, unmentioned variables keep their
value); the environment then moves observed and hidden variables to the next decision state
within the transition rules, while controlled variables keep the values the effects gave
them. Every decision state lies in the domains and satisfies the assumptions.

Named parts (``guard:F.c``, ``env:id``, ``assume:id``, ``assume:domain:h`` for a hidden
variable's domain, ``init:id``) can be left out, so an obligation can be checked against
exactly the parts a proof says it relied on.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from fractions import Fraction

from medvla_safety.runtime.expr.nodes import (
    Abs,
    And,
    Arith,
    Cmp,
    Const,
    Def,
    Enabled,
    EnumLit,
    Expr,
    Implies,
    Ite,
    Kind,
    Lit,
    MinMax,
    Neg,
    Not,
    Or,
    Type,
    Var,
)
from medvla_safety.runtime.spec.compiled import Function, Spec, Variable

__all__ = ["Script", "Writer", "real_literal"]

Named = tuple[str | None, str]
"""An SMT-LIB Boolean term and the name of the spec part it comes from (None: always)."""


def real_literal(q: Fraction) -> str:
    """An exact real literal: ``7/20`` as ``(/ 7.0 20.0)``."""
    body = (
        f"{abs(q.numerator)}.0"
        if q.denominator == 1
        else (f"(/ {abs(q.numerator)}.0 {q.denominator}.0)")
    )
    return f"(- {body})" if q < 0 else body


def _int_literal(n: int) -> str:
    return f"(- {-n})" if n < 0 else str(n)


def _sym(text: str) -> str:
    if "|" in text or "\\" in text:
        raise ValueError(f"name {text!r} cannot be an SMT-LIB symbol")
    return f"|{text}|"


class Writer:
    """SMT-LIB terms for the states, actions and steps of one spec."""

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.enums: dict[str, tuple[str, ...]] = {}
        for v in spec.variables.values():
            if v.type.kind is Kind.ENUM:
                self.enums[v.type.name] = v.type.members
        self.labels = [a.label for a in spec.actions]
        # execution-instant tags: each reads its decision state's variables, but the drifting
        # hidden ones (see :meth:`execution`)
        self._instants: dict[str, str] = {}

    # ---- names ----------------------------------------------------------------------------
    def sort(self, t: Type) -> str:
        """The SMT-LIB sort of a language type."""
        if t.kind is Kind.BOOL:
            return "Bool"
        if t.kind is Kind.INT:
            return "Int"
        if t.kind is Kind.REAL:
            return "Real"
        return _sym(f"E.{t.name}")

    def member(self, t: Type, name: str) -> str:
        """The constructor of enum member ``name`` of ``t``."""
        return _sym(f"E.{t.name}.{name}")

    def action(self, label: str) -> str:
        """The constructor of action ``label`` (``INSERT``, ``operator:reset``)."""
        return _sym(f"A.{label}")

    def var(self, tag: str, name: str) -> str:
        """The symbol of variable ``name`` in the state tagged ``tag``."""
        base = self._instants.get(tag)
        if base is not None and name not in self._drifting():
            tag = base
        return _sym(f"{tag}.{name}")

    def _drifting(self) -> Collection[str]:
        timing = self.spec.timing
        return () if timing is None else timing.drift_per_s

    def execution(self, function: str, tag: str) -> tuple[str, list[str], list[Named]]:
        """An instant of ``function``'s execution after the decision state ``tag``.

        From the spec's ``time:`` section (docs/prover.md, "Time"): the real age of the state
        is its age on the gate's clock (at most the gate's limit) plus the clock skew (at most
        the spec's), not negative; the execution has run for at most the function's duration;
        the state was measured after the previous function finished, so each drifting hidden
        variable has its value in ``tag`` at the measurement (``time:measured-after-last-action``)
        and lies within its rate times the time elapsed of it; every other variable keeps its
        value.

        Returns:
            The instant's tag (read with :meth:`term`), the declarations of its new symbols,
            and its named constraints.
        """
        timing = self.spec.timing
        assert timing is not None
        at = f"{tag}@exec"
        self._instants[at] = tag
        age, skew, run = (_sym(f"{at}.{n}") for n in ("$age", "$skew", "$run"))
        decls = [f"(declare-const {t} Real)" for t in (age, skew, run)]
        elapsed = f"(+ {age} {skew} {run})"
        parts: list[Named] = [
            ("time:max-state-age", f"(<= {age} {real_literal(timing.max_state_age_s)})"),
            ("assume:time:clock-skew", f"(<= {skew} {real_literal(timing.max_clock_skew_s)})"),
            (None, f"(>= (+ {age} {skew}) 0.0)"),
            (None, f"(>= {run} 0.0)"),
            (
                f"assume:time:duration:{function}",
                f"(<= {run} {real_literal(timing.duration_s[function])})",
            ),
        ]
        for name, rate in timing.drift_per_s.items():
            v = self.spec.variables[name]
            moved, now = self.var(at, name), self.var(tag, name)
            # the value at the measurement: the decision state's (time:measured-after-last-action)
            measured = _sym(f"{at}.$measured.{name}")
            decls.append(f"(declare-const {moved} {self.sort(v.type)})")
            decls.append(f"(declare-const {measured} {self.sort(v.type)})")
            parts.append(("time:measured-after-last-action", f"(= {measured} {now})"))
            diff = self._real(f"(- {moved} {measured})", self.sort(v.type))
            bound = f"(* {real_literal(rate)} {elapsed})"
            parts.append(
                (
                    f"assume:time:drift:{name}",
                    f"(and (<= {diff} {bound}) (<= (- {diff}) {bound}))",
                )
            )
        return at, decls, parts

    def act(self, tag: str) -> str:
        """The symbol of the action taken from the state tagged ``tag``."""
        return _sym(f"{tag}#action")

    def preamble(self) -> list[str]:
        """Sort declarations: one datatype per enum type, and the actions."""
        out = ["(set-logic ALL)"]
        for name, members in self.enums.items():
            cons = " ".join(f"({_sym(f'E.{name}.{m}')})" for m in members)
            out.append(f"(declare-datatype {_sym(f'E.{name}')} ({cons}))")
        cons = " ".join(f"({self.action(lbl)})" for lbl in self.labels)
        out.append(f"(declare-datatype |Action| ({cons}))")
        return out

    def declare(self, tag: str, with_action: bool) -> list[str]:
        """Declarations of one state's variables (and of the action taken from it)."""
        out = [
            f"(declare-const {self.var(tag, n)} {self.sort(v.type)})"
            for n, v in self.spec.variables.items()
        ]
        if with_action:
            out.append(f"(declare-const {self.act(tag)} |Action|)")
        return out

    # ---- expressions ----------------------------------------------------------------------
    def term(self, expr: Expr, now: str, nxt: str | None = None) -> str:
        """``expr`` over the state tagged ``now`` (``next(x)`` reads the state ``nxt``)."""
        return self._t(expr, now, nxt)[0]

    def term_as(self, expr: Expr, t: Type, now: str, nxt: str | None = None) -> str:
        """``expr`` as a term of ``t``'s sort: an integer expression for a real is widened."""
        text, sort = self._t(expr, now, nxt)
        return self._real(text, sort) if t.kind is Kind.REAL else text

    def _t(self, e: Expr, now: str, nxt: str | None) -> tuple[str, str]:
        if isinstance(e, Lit | Const):
            assert e.type is not None
            return self.literal(e.value, e.type), self.sort(e.type)
        if isinstance(e, EnumLit):
            assert e.type is not None
            return self.member(e.type, e.value), self.sort(e.type)
        if isinstance(e, Var):
            assert e.type is not None
            if e.next and nxt is None:
                raise ValueError(f"next({e.name}) outside a step")
            return self.var(nxt if e.next and nxt else now, e.name), self.sort(e.type)
        if isinstance(e, Def | Enabled):
            return self._t(e.body, now, nxt)
        if isinstance(e, Not):
            return f"(not {self._t(e.arg, now, nxt)[0]})", "Bool"
        if isinstance(e, Neg):
            a, s = self._t(e.arg, now, nxt)
            return f"(- {a})", s
        if isinstance(e, And | Or):
            op = "and" if isinstance(e, And) else "or"
            return f"({op} {' '.join(self._t(a, now, nxt)[0] for a in e.args)})", "Bool"
        if isinstance(e, Implies):
            a, b = self._t(e.left, now, nxt)[0], self._t(e.right, now, nxt)[0]
            return f"(=> {a} {b})", "Bool"
        if isinstance(e, Cmp):
            (a, b), _ = self._pair(e.left, e.right, now, nxt)
            if e.op == "==":
                return f"(= {a} {b})", "Bool"
            if e.op == "!=":
                return f"(not (= {a} {b}))", "Bool"
            return f"({e.op} {a} {b})", "Bool"
        if isinstance(e, Arith):
            if e.op == "/":
                a = self._real(*self._t(e.left, now, nxt))
                b = self._real(*self._t(e.right, now, nxt))
                return f"(/ {a} {b})", "Real"
            (a, b), s = self._pair(e.left, e.right, now, nxt)
            return f"({e.op} {a} {b})", s
        if isinstance(e, Abs):
            a, s = self._t(e.arg, now, nxt)
            zero = "0" if s == "Int" else "0.0"
            return f"(ite (>= {a} {zero}) {a} (- {a}))", s
        if isinstance(e, MinMax):
            (a, b), s = self._pair(e.left, e.right, now, nxt)
            op = "<=" if e.op == "min" else ">="
            return f"(ite ({op} {a} {b}) {a} {b})", s
        if isinstance(e, Ite):
            c = self._t(e.cond, now, nxt)[0]
            (a, b), s = self._pair(e.then, e.orelse, now, nxt)
            return f"(ite {c} {a} {b})", s
        raise TypeError(f"no SMT-LIB form for {type(e).__name__}")

    def _pair(
        self, left: Expr, right: Expr, now: str, nxt: str | None
    ) -> tuple[tuple[str, str], str]:
        a, sa = self._t(left, now, nxt)
        b, sb = self._t(right, now, nxt)
        if {sa, sb} == {"Int", "Real"}:
            return (self._real(a, sa), self._real(b, sb)), "Real"
        return (a, b), sa

    @staticmethod
    def _real(text: str, sort: str) -> str:
        return f"(to_real {text})" if sort == "Int" else text

    def literal(self, value: object, t: Type) -> str:
        """A literal of type ``t``."""
        if t.kind is Kind.BOOL:
            return "true" if value else "false"
        if t.kind is Kind.INT:
            assert isinstance(value, int)
            return _int_literal(int(value))
        if t.kind is Kind.REAL:
            assert isinstance(value, int | Fraction | float) and not isinstance(value, bool)
            return real_literal(Fraction(value))
        assert isinstance(value, str)
        return self.member(t, value)

    # ---- the transition system ------------------------------------------------------------
    def in_domain(self, v: Variable, symbol: str) -> str | None:
        """``symbol`` lies in the range of ``v`` (None: booleans and enums)."""
        if v.lo is None or v.hi is None:
            return None
        lo, hi = self.literal(v.lo, v.type), self.literal(v.hi, v.type)
        return f"(and (<= {lo} {symbol}) (<= {symbol} {hi}))"

    def domain_name(self, v: Variable) -> str | None:
        """Hidden variables' domains are assumptions about the world, so they are named."""
        return f"assume:domain:{v.name}" if v.kind == "hidden" else None

    def state_facts(self, tag: str) -> list[Named]:
        """Domains and assumptions of the decision state ``tag``."""
        out: list[Named] = []
        for n, v in self.spec.variables.items():
            d = self.in_domain(v, self.var(tag, n))
            if d is not None:
                out.append((self.domain_name(v), d))
        out += [(f"assume:{a.id}", self.term(a.expr, tag)) for a in self.spec.assumptions]
        return out

    def init(self, tag: str) -> list[Named]:
        """The initial condition (controlled variables' initial values and ``init``)."""
        return [(f"init:{c.id}", self.term(c.expr, tag)) for c in self.spec.init]

    def guard(self, action: Function, tag: str, clauses: Collection[str] | None = None) -> str:
        """``action``'s guard in ``tag`` (only the named ``clauses`` when given)."""
        parts = [
            self.term(c.expr, tag)
            for c in action.clauses
            if clauses is None or f"guard:{action.label}.{c.id}" in clauses
        ]
        return conj(parts)

    def taken(self, tag: str, label: str) -> str:
        """The action taken from ``tag`` is ``label``."""
        return f"(= {self.act(tag)} {self.action(label)})"

    def effects(self, pre: str, mid: str) -> list[Named]:
        """What the action taken from ``pre`` does: ``pre`` → ``mid``."""
        out: list[Named] = []
        for name, v in self.spec.variables.items():
            m, changed = self.var(mid, name), []
            for action in self.spec.actions:
                e = action.effect_on(name)
                if e is None:
                    continue
                is_a = self.taken(pre, action.label)
                changed.append(is_a)
                if e.kind == "set":
                    value, sort = self._t(e.exprs[0], pre, None)
                    if v.type.kind is Kind.REAL:
                        value = self._real(value, sort)
                    out.append((None, f"(=> {is_a} (= {m} {value}))"))
                    continue
                if e.kind == "one_of":
                    # one of the listed values (wf:effects-in-domain checks they are in range)
                    options = [f"(= {m} {self._coerce(x, v, pre)})" for x in e.exprs]
                    out.append((None, f"(=> {is_a} {disj(options)})"))
                    continue
                if e.kind == "between":
                    lo, hi = (self._coerce(x, v, pre) for x in e.exprs)
                    out.append((None, f"(=> {is_a} (and (<= {lo} {m}) (<= {m} {hi})))"))
                # 'any' and 'between' pick a value in the variable's domain
                d = self.in_domain(v, m)
                if d is not None:
                    out.append((self.domain_name(v), f"(=> {is_a} {d})"))
            keep = f"(= {m} {self.var(pre, name)})"
            out.append((None, f"(=> (not {disj(changed)}) {keep})" if changed else keep))
        return out

    def _coerce(self, x: Expr, v: Variable, tag: str) -> str:
        text, sort = self._t(x, tag, None)
        return self._real(text, sort) if v.type.kind is Kind.REAL else text

    def environment(self, mid: str, post: str) -> list[Named]:
        """What may change between decisions: ``mid`` → ``post``."""
        out: list[Named] = []
        for name, v in self.spec.variables.items():
            if v.kind == "controlled":
                out.append((None, f"(= {self.var(post, name)} {self.var(mid, name)})"))
        for rule in self.spec.environment:
            if rule.transition:
                out.append((f"env:{rule.id}", self.term(rule.expr, mid, post)))
        return out

    def guards(self, pre: str) -> list[Named]:
        """The action taken from ``pre`` has its guard, clause by clause."""
        return [
            (f"guard:{a.label}.{c.id}", f"(=> {self.taken(pre, a.label)} {self.term(c.expr, pre)})")
            for a in self.spec.actions
            for c in a.clauses
        ]

    def step(self, pre: str, mid: str, post: str) -> list[Named]:
        """One whole step, ``pre`` → ``post`` (``post``'s state facts included)."""
        return [
            *self.guards(pre),
            *self.effects(pre, mid),
            *self.environment(mid, post),
            *self.state_facts(post),
        ]


def conj(items: list[str]) -> str:
    """The conjunction of ``items`` (``true`` when empty)."""
    if not items:
        return "true"
    return items[0] if len(items) == 1 else f"(and {' '.join(items)})"


def disj(items: list[str]) -> str:
    """The disjunction of ``items`` (``false`` when empty)."""
    if not items:
        return "false"
    return items[0] if len(items) == 1 else f"(or {' '.join(items)})"


class Script:
    """One SMT-LIB script: a path of states, named parts kept or left out, one query.

    Args:
        writer: The spec's writer.
        keep: Names of the parts to assert (None: all). Unnamed parts are always asserted.
    """

    def __init__(self, writer: Writer, keep: Collection[str] | None = None) -> None:
        self.w = writer
        self.keep = keep
        self.lines = writer.preamble()
        self.used: set[str] = set()

    def tag(self, i: int) -> str:
        """The tag of the i-th decision state."""
        return f"s{i}"

    def states(self, n: int, init: bool) -> None:
        """Declare a path of ``n`` decision states, its steps and (optionally) its init."""
        for i in range(n):
            self.lines += self.w.declare(self.tag(i), with_action=i < n - 1)
            if i < n - 1:
                self.lines += self.w.declare(f"m{i}", with_action=False)
        self.assert_named(self.w.state_facts(self.tag(0)))
        if init:
            self.assert_named(self.w.init(self.tag(0)))
        for i in range(n - 1):
            self.assert_named(self.w.step(self.tag(i), f"m{i}", self.tag(i + 1)))

    def assert_named(self, parts: list[Named]) -> None:
        """Assert the parts this script keeps."""
        for name, text in parts:
            if name is None or self.keep is None or name in self.keep:
                if name is not None:
                    self.used.add(name)
                self.lines.append(f"(assert {text})")

    def add(self, text: str) -> None:
        """Assert ``text``."""
        self.lines.append(f"(assert {text})")

    def each(self, n: int, fn: Callable[[str], str]) -> None:
        """Assert ``fn(tag)`` in each of the first ``n`` states."""
        for i in range(n):
            self.add(fn(self.tag(i)))

    def text(self) -> str:
        """The whole script, ending in ``(check-sat)``."""
        return "\n".join([*self.lines, "(check-sat)"]) + "\n"
