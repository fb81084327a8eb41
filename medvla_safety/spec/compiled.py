"""The checked spec: typed guards, effects, environment rules and properties.

:func:`compile_spec` turns a :class:`~medvla_safety.spec.model.SpecModel` (the document's
shape) into a :class:`Spec` whose every expression is typed, with all problems reported at
once, each located in the spec file. The same typed expressions feed the prover (Z3), the
runtime gate (compiled Python) and reports (text).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from types import MappingProxyType
from typing import Any, Literal

from medvla_safety import canonical
from medvla_safety.errors import SpecError, SpecIssue, closest
from medvla_safety.expr.check import Scope, VarInfo, check, state_vars
from medvla_safety.expr.compile import CompiledPredicate, compile_predicate, compile_value
from medvla_safety.expr.nodes import (
    BOOL,
    INT,
    REAL,
    Abs,
    And,
    Arith,
    Cmp,
    Const,
    Def,
    Expr,
    Implies,
    Kind,
    Lit,
    Type,
    Var,
    enum_type,
)
from medvla_safety.expr.parse import KEYWORDS, parse
from medvla_safety.expr.reference import evaluate
from medvla_safety.expr.text import format_value, to_text
from medvla_safety.spec.model import (
    ActionProperty,
    AlwaysEnabledProperty,
    BetweenModel,
    ClauseModel,
    ConstantModel,
    DefinitionModel,
    FunctionModel,
    InvariantProperty,
    LatchProperty,
    LiveProperty,
    OneOfModel,
    ReachableProperty,
    SpecModel,
    StepProperty,
    TerminatesProperty,
)
from medvla_safety.spec.ref import SpecRef
from medvla_safety.spec.task import Task
from medvla_safety.spec.yaml_source import Located, PathKey

__all__ = [
    "Action",
    "Assumption",
    "Clause",
    "Effect",
    "EnvRule",
    "Property",
    "Spec",
    "Variable",
    "compile_spec",
]

Role = Literal["observed", "controlled", "hidden"]
MAX_INT_MAGNITUDE = 2**53


@dataclass(frozen=True)
class Variable:
    """A state variable of the spec."""

    name: str
    type: Type
    role: Role
    lo: int | Fraction | None = None
    hi: int | Fraction | None = None
    unit: str | None = None
    description: str | None = None
    measures: str | None = None
    error_bound: Fraction | None = None
    valid_when: Expr | None = None
    initial: bool | int | float | str | None = None

    @property
    def info(self) -> VarInfo:
        """The checker's view of this variable."""
        return VarInfo(self.name, self.type, self.role, self.lo, self.hi)

    def domain_text(self) -> str:
        """The domain as a person reads it: ``bool``, ``[0, 1]``, ``{a, b}``."""
        if self.type.kind is Kind.BOOL:
            return "bool"
        if self.type.kind is Kind.ENUM:
            return "{" + ", ".join(self.type.members) + "}"
        return f"{self.type} [{format_value(self.lo)}, {format_value(self.hi)}]"


@dataclass(frozen=True)
class Clause:
    """A named part of a guard or of the initial condition."""

    id: str
    expr: Expr
    text: str
    description: str | None = None


@dataclass(frozen=True)
class Effect:
    """What a function does to one variable."""

    var: str
    kind: Literal["set", "any", "between", "one_of"]
    exprs: tuple[Expr, ...]
    text: str


@dataclass(frozen=True)
class Action:
    """A function of the action space, or an operator action."""

    name: str
    category: str
    description: str | None
    clauses: tuple[Clause, ...]
    guard: Expr
    effects: tuple[Effect, ...]
    is_operator: bool = False

    @property
    def label(self) -> str:
        """The name in traces: functions as-is, operator actions as ``operator:NAME``."""
        return f"operator:{self.name}" if self.is_operator else self.name

    def effect_on(self, var: str) -> Effect | None:
        """This action's effect on ``var``, if it has one."""
        for e in self.effects:
            if e.var == var:
                return e
        return None


@dataclass(frozen=True)
class EnvRule:
    """An environment rule: what may change between decisions."""

    id: str
    description: str | None
    expr: Expr
    text: str
    transition: bool


@dataclass(frozen=True)
class Assumption:
    """A condition assumed in every state (perception bounds, state-only rules)."""

    id: str
    expr: Expr
    text: str
    origin: str


@dataclass(frozen=True)
class Property:
    """A property to prove, with its typed parts."""

    id: str
    kind: str
    description: str | None = None
    hazards: tuple[str, ...] = ()
    requirement: str | None = None
    condition: Expr | None = None
    measure: Expr | None = None
    function: str | None = None
    functions: tuple[str, ...] = ()
    allowed: tuple[str, ...] = ()
    cleared_by: tuple[str, ...] = ()
    flag: str | None = None
    depth: int | None = None
    within: int | None = None
    texts: Mapping[str, str] = field(default_factory=dict)


class Spec:
    """A checked task spec. Build one with :func:`medvla_safety.spec.load_spec`.

    Attributes:
        id: The versioned id (``electrode-implantation-v1``).
        version: The semantic version.
        sha256: Hash of the canonical document; certificates and audit records name it.
        task: The halt function, goal, instructions and fault vocabulary.
        variables: State variables in declaration order.
        functions: The action space in declaration order.
        operator: Operator-only actions (e.g. clearing the E-stop latch).
    """

    def __init__(
        self,
        model: SpecModel,
        file: str | None,
        constants: dict[str, Const],
        variables: dict[str, Variable],
        definitions: dict[str, Def],
        functions: dict[str, Action],
        operator: dict[str, Action],
        init: tuple[Clause, ...],
        environment: tuple[EnvRule, ...],
        assumptions: tuple[Assumption, ...],
        properties: tuple[Property, ...],
        task: Task,
    ) -> None:
        self.model = model
        self.file = file
        self.id = model.id
        self.version = model.version
        self.title = model.title
        self.description = model.description
        self.hazards = dict(model.hazards)
        self.constants = constants
        self.variables = variables
        self.definitions = definitions
        self.functions = functions
        self.operator = operator
        self.init = init
        self.environment = environment
        self.assumptions = assumptions
        self.properties = properties
        self.task = task
        self.sha256 = canonical_hash(model)

    def __repr__(self) -> str:
        return f"<Spec {self.id} {self.version} sha256={self.sha256[:12]}…>"

    @cached_property
    def ref(self) -> SpecRef:
        """This spec's identity: id, version and canonical hash."""
        return SpecRef(self.id, self.version, self.sha256)

    @property
    def function_names(self) -> tuple[str, ...]:
        """The action space, in declaration order."""
        return tuple(self.functions)

    @property
    def actions(self) -> tuple[Action, ...]:
        """Functions then operator actions."""
        return (*self.functions.values(), *self.operator.values())

    @cached_property
    def gate_variables(self) -> tuple[Variable, ...]:
        """The variables the gate reads: observed and controlled, never hidden."""
        return tuple(v for v in self.variables.values() if v.role != "hidden")

    @cached_property
    def compiled_guards(self) -> dict[str, CompiledPredicate]:
        """Each function's guard compiled to a plain Python predicate."""
        return {n: compile_predicate(a.guard, f"guard_{n}") for n, a in self.functions.items()}

    @cached_property
    def _compiled_effects(
        self,
    ) -> dict[str, tuple[tuple[str, Callable[[Mapping[str, Any]], Any]], ...]]:
        out = {}
        for action in self.actions:
            sets = tuple(
                (e.var, compile_value(e.exprs[0], f"effect_{action.name}_{e.var}"))
                for e in action.effects
                if e.kind == "set" and self.variables[e.var].role == "controlled"
            )
            out[action.label] = sets
        return out

    def allowed(self, state: Mapping[str, Any]) -> frozenset[str]:
        """F(s): the functions whose guards hold in ``state`` (a validated state).

        Example:
            >>> from medvla_safety.spec import load_spec
            >>> spec = load_spec("electrode-implantation-v1")
            >>> "E_STOP" in spec.allowed(spec.example_state())
            True
        """
        return frozenset(n for n, g in self.compiled_guards.items() if g(state))

    def apply_effects(self, state: Mapping[str, Any], action: str) -> dict[str, Any]:
        """The controlled variables after ``action`` runs in ``state`` (deterministic effects).

        Observed variables are what the plant measures next; this gives the rest.
        """
        updates = {var: fn(state) for var, fn in self._compiled_effects[action]}
        return updates

    def example_state(self) -> dict[str, Any]:
        """A state with every gate variable at a plausible value (for docs and tests).

        Numbers sit at the middle of their range, booleans false, enums at their first member.
        """
        out: dict[str, Any] = {}
        for v in self.gate_variables:
            if v.type.kind is Kind.BOOL:
                out[v.name] = False
            elif v.type.kind is Kind.ENUM:
                out[v.name] = v.type.members[0]
            elif v.type.kind is Kind.INT:
                assert v.lo is not None
                out[v.name] = int(v.lo)
            else:
                assert v.lo is not None and v.hi is not None
                out[v.name] = float((Fraction(v.lo) + Fraction(v.hi)) / 2)
        return out


def canonical_json(model: SpecModel) -> str:
    """The spec document in the canonical JSON form (:mod:`medvla_safety.canonical`)."""
    return canonical.canonical_json(model.model_dump(mode="json"))


def canonical_hash(model: SpecModel) -> str:
    """sha256 of :func:`canonical_json`: formatting and comments do not change it."""
    return canonical.canonical_sha256(model.model_dump(mode="json"))


def _number(value: object) -> int | Fraction:
    """A YAML number as an exact value: 0.35 means 7/20, not the float nearest it."""
    if isinstance(value, bool):
        raise TypeError("a boolean is not a number")
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r} is not a finite number")
        return Fraction(repr(value))
    raise TypeError(f"{value!r} is not a number")


class _Compiler:
    def __init__(self, model: SpecModel, located: Located | None) -> None:
        self.model = model
        self.located = located
        self.issues: list[SpecIssue] = []
        self.constants: dict[str, Const] = {}
        self.variables: dict[str, Variable] = {}
        self.definitions: dict[str, Def] = {}
        self.functions: dict[str, Action] = {}
        self.operator: dict[str, Action] = {}

    # ---- reporting --------------------------------------------------------------------
    def issue(self, message: str, path: PathKey, hint: str | None = None) -> None:
        if self.located is not None:
            self.issues.append(self.located.issue(message, path, hint))
        else:
            from medvla_safety.spec.yaml_source import format_path

            self.issues.append(SpecIssue(message, path=format_path(path), hint=hint))

    def expr(self, text: str, path: PathKey, scope: Scope, expect: Type = BOOL) -> Expr | None:
        from medvla_safety.expr.parse import Source
        from medvla_safety.spec.yaml_source import format_path

        src = (
            self.located.source(text, path)
            if self.located is not None
            else Source(text, path=format_path(path))
        )
        try:
            return check(parse(src), scope, src, expect)
        except SpecError as err:
            self.issues.extend(err.issues)
            return None

    def scope(self, context: str, **flags: bool) -> Scope:
        return Scope(
            variables={n: v.info for n, v in self.variables.items()},
            constants=self.constants,
            definitions=self.definitions,
            guards={n: a.guard for n, a in self.functions.items()},
            context=context,
            **flags,
        )

    # ---- sections ---------------------------------------------------------------------
    def run(self) -> Spec:
        self.compile_constants()
        self.compile_variables()
        self.compile_definitions()
        self.functions = self.compile_actions("functions", is_operator=False)
        self.operator = self.compile_actions("operator", is_operator=True)
        init = self.compile_init()
        environment, assumptions = self.compile_environment()
        properties = self.compile_properties()
        task = self.compile_task()
        if self.issues:
            raise SpecError(self.issues)
        return Spec(
            self.model,
            self.located.file if self.located else None,
            self.constants,
            self.variables,
            self.definitions,
            self.functions,
            self.operator,
            init,
            environment,
            assumptions,
            properties,
            task,
        )

    def compile_constants(self) -> None:
        for name, raw in self.model.constants.items():
            path: PathKey = ("constants", name)
            if name in KEYWORDS:
                self.issue(f"{name!r} is a keyword and cannot name a constant", path)
                continue
            cm = raw if isinstance(raw, ConstantModel) else ConstantModel(value=raw)
            value: bool | int | Fraction
            if isinstance(cm.value, bool):
                value, t = cm.value, BOOL
            else:
                value = _number(cm.value)
                t = INT if isinstance(value, int) else REAL
                if cm.positive and value <= 0:
                    self.issue(f"constant {name!r} must be positive, but is {cm.value}", path)
                if cm.non_negative and value < 0:
                    self.issue(f"constant {name!r} must not be negative, but is {cm.value}", path)
            self.constants[name] = Const(name, value, type=t)
        for suffix_lo, suffix_hi in (("_lo", "_hi"), ("_min", "_max")):
            for name, c in self.constants.items():
                if not name.endswith(suffix_lo):
                    continue
                other = name[: -len(suffix_lo)] + suffix_hi
                if other in self.constants:
                    lo, hi = c.value, self.constants[other].value
                    if isinstance(lo, bool) or isinstance(hi, bool):
                        continue
                    if not lo < hi:
                        self.issue(
                            f"constant {name!r} ({format_value(lo)}) must be below "
                            f"{other!r} ({format_value(hi)})",
                            ("constants", name),
                        )

    def bound(self, raw: object, path: PathKey) -> int | Fraction | None:
        if isinstance(raw, str):
            scope = Scope(constants=self.constants, allow_state=False, context="a bound")
            typed = self.expr(raw, path, scope, REAL)
            if typed is None:
                return None
            value = evaluate(typed, {})
            assert isinstance(value, int | Fraction) and not isinstance(value, bool)
            return value
        try:
            return _number(raw)
        except (TypeError, ValueError) as exc:
            self.issue(str(exc), path)
            return None

    def compile_variables(self) -> None:
        pending: list[tuple[str, Any]] = []
        for name, raw in self.model.state.items():
            path: PathKey = ("state", name)
            if name in KEYWORDS:
                self.issue(f"{name!r} is a keyword and cannot name a variable", path)
                continue
            if name in self.constants:
                self.issue(f"{name!r} names both a constant and a variable", path)
                continue
            lo = hi = None
            if raw.type == "bool":
                t = BOOL
                if raw.range is not None or raw.values is not None:
                    self.issue(f"boolean {name!r} takes no range or values", path)
            elif raw.type == "enum":
                if not raw.values:
                    self.issue(f"enum {name!r} needs 'values'", path)
                    continue
                if len(set(raw.values)) != len(raw.values):
                    self.issue(f"enum {name!r} lists a value twice", (*path, "values"))
                t = enum_type(name, tuple(raw.values))
                if raw.range is not None:
                    self.issue(f"enum {name!r} takes no range", path)
            else:
                t = INT if raw.type == "int" else REAL
                if raw.range is None:
                    self.issue(
                        f"{raw.type} variable {name!r} needs a range [lo, hi]",
                        path,
                        "every number the gate reads must have a domain",
                    )
                    continue
                lo = self.bound(raw.range[0], (*path, "range", 0))
                hi = self.bound(raw.range[1], (*path, "range", 1))
                if lo is None or hi is None:
                    continue
                if t == INT and (Fraction(lo).denominator != 1 or Fraction(hi).denominator != 1):
                    self.issue(f"int variable {name!r} needs whole-number bounds", (*path, "range"))
                    continue
                if t == INT:
                    lo, hi = int(lo), int(hi)
                    if max(abs(lo), abs(hi)) > MAX_INT_MAGNITUDE:
                        self.issue(f"int variable {name!r} exceeds ±2^53", (*path, "range"))
                if not lo <= hi or (t == REAL and lo == hi):
                    self.issue(
                        f"range of {name!r} is empty or a point: [{format_value(lo)}, "
                        f"{format_value(hi)}]",
                        (*path, "range"),
                    )
            if raw.values is not None and raw.type != "enum":
                self.issue(f"only enums take 'values' ({name!r} is {raw.type})", path)
            initial = self.initial_value(name, raw, t, lo, hi, path)
            self.variables[name] = Variable(
                name,
                t,
                raw.kind,
                lo,
                hi,
                raw.unit,
                raw.description,
                raw.measures,
                initial=initial,
            )
            pending.append((name, raw))
        # measurement links, once every variable is known
        for name, raw in pending:
            path = ("state", name)
            var = self.variables[name]
            if raw.measures is None:
                if raw.error_bound is not None or raw.valid_when is not None:
                    self.issue(
                        f"{name!r} has an error bound but measures nothing",
                        path,
                        "add 'measures: <hidden variable>'",
                    )
                continue
            target = self.variables.get(raw.measures)
            if target is None:
                near = closest(raw.measures, self.variables)
                self.issue(
                    f"{name!r} measures unknown variable {raw.measures!r}",
                    (*path, "measures"),
                    f"did you mean {near!r}?" if near else None,
                )
                continue
            if target.role != "hidden":
                self.issue(
                    f"{name!r} measures {raw.measures!r}, which must be kind: hidden",
                    (*path, "measures"),
                )
            if var.role == "hidden":
                self.issue(f"hidden variable {name!r} cannot be a measurement", path)
            if not (var.type.numeric and target.type.numeric):
                self.issue(f"{name!r} and {raw.measures!r} must both be numbers", path)
                continue
            if raw.error_bound is None:
                self.issue(
                    f"{name!r} measures {raw.measures!r} but gives no error_bound",
                    path,
                    "add 'error_bound: <constant>'",
                )
                continue
            bound = self.bound(raw.error_bound, (*path, "error_bound"))
            if bound is None:
                continue
            if bound < 0:
                self.issue(f"error bound of {name!r} is negative", (*path, "error_bound"))
            valid_when = None
            if raw.valid_when is not None:
                valid_when = self.expr(
                    raw.valid_when,
                    (*path, "valid_when"),
                    self.scope(f"valid_when of {name!r}", allow_hidden=False),
                )
            self.variables[name] = dataclasses.replace(
                var, error_bound=Fraction(bound), valid_when=valid_when
            )

    def initial_value(
        self, name: str, raw: Any, t: Type, lo: Any, hi: Any, path: PathKey
    ) -> bool | int | float | str | None:
        value = raw.initial
        if value is None:
            return None
        ipath: PathKey = (*path, "initial")
        if raw.kind != "controlled":
            self.issue(
                f"only controlled variables take an initial value ({name!r} is {raw.kind})",
                ipath,
                "state initial conditions in 'init' instead",
            )
            return None
        ok = {
            Kind.BOOL: isinstance(value, bool),
            Kind.INT: isinstance(value, int) and not isinstance(value, bool),
            Kind.REAL: isinstance(value, int | float) and not isinstance(value, bool),
            Kind.ENUM: isinstance(value, str) and value in t.members,
        }[t.kind]
        if not ok or (isinstance(value, float) and not math.isfinite(value)):
            self.issue(f"initial value {value!r} of {name!r} is not a {t}", ipath)
            return None
        if t.numeric and lo is not None and hi is not None and not lo <= _number(value) <= hi:
            self.issue(f"initial value {value!r} of {name!r} is outside its range", ipath)
            return None
        return float(value) if t.kind is Kind.REAL else value

    def compile_definitions(self) -> None:
        raw_defs = {
            n: (d.expr if isinstance(d, DefinitionModel) else d)
            for n, d in self.model.definitions.items()
        }
        state: dict[str, str] = {}

        def resolve(name: str, chain: tuple[str, ...]) -> None:
            if state.get(name) == "done":
                return
            if name in chain:
                cycle = " -> ".join((*chain[chain.index(name) :], name))
                self.issue(
                    f"definitions refer to each other in a cycle: {cycle}", ("definitions", name)
                )
                state[name] = "done"
                return
            text = raw_defs[name]
            try:
                surface = parse(text)
            except SpecError:
                surface = None
            if surface is not None:
                from medvla_safety.expr.nodes import Name, walk

                for n in walk(surface):
                    if isinstance(n, Name) and n.ident in raw_defs and n.ident != name:
                        resolve(n.ident, (*chain, name))
            path: PathKey = ("definitions", name)
            if isinstance(self.model.definitions[name], DefinitionModel):
                path = (*path, "expr")
            typed = self._any_type(text, path, self.scope(f"definition {name!r}"))
            if typed is not None:
                self.definitions[name] = Def(name, typed, type=typed.type)
            state[name] = "done"

        for name in raw_defs:
            if name in KEYWORDS or name in self.variables or name in self.constants:
                self.issue(
                    f"definition {name!r} clashes with a keyword, variable or constant",
                    ("definitions", name),
                )
                continue
            resolve(name, ())

    def _any_type(self, text: str, path: PathKey, scope: Scope) -> Expr | None:
        from medvla_safety.expr.check import _Checker
        from medvla_safety.expr.parse import Source

        src = self.located.source(text, path) if self.located else Source(text)
        try:
            return _Checker(scope, src).typed(parse(src))
        except SpecError as err:
            self.issues.extend(err.issues)
            return None

    def clauses(self, requires: object, path: PathKey, scope: Scope) -> tuple[Clause, ...]:
        items = requires if isinstance(requires, list) else [requires]
        out: list[Clause] = []
        for i, item in enumerate(items):
            ipath: PathKey = (*path, i) if isinstance(requires, list) else path
            if isinstance(item, str):
                text, cid, desc = item, None, None
                if item.strip() in self.definitions or item.strip() in self.variables:
                    cid = item.strip()
            else:
                assert isinstance(item, ClauseModel)
                text, cid, desc = item.expr, item.id, item.description
                ipath = (*ipath, "expr")
            typed = self.expr(text, ipath, scope)
            if typed is None:
                continue
            out.append(Clause(cid or f"requires[{i}]", typed, text.strip(), desc))
        ids = [c.id for c in out]
        for cid in {c for c in ids if ids.count(c) > 1}:
            self.issue(f"clause id {cid!r} is used twice", path)
        return tuple(out)

    def compile_actions(self, section: str, *, is_operator: bool) -> dict[str, Action]:
        raw_actions = self.model.operator if is_operator else self.model.functions
        out: dict[str, Action] = {}
        for name, raw in raw_actions.items():
            path: PathKey = (section, name)
            kind = "operator action" if is_operator else "function"
            guard_scope = self.scope(f"the guard of {kind} {name!r}", allow_hidden=False)
            clauses = self.clauses(raw.requires, (*path, "requires"), guard_scope)
            guard: Expr
            if not clauses:
                guard = Lit(True, type=BOOL)
            elif len(clauses) == 1:
                guard = clauses[0].expr
            else:
                guard = And(tuple(c.expr for c in clauses), type=BOOL)
            effects = self.effects(name, kind, raw.effect, (*path, "effect"))
            category = raw.category if isinstance(raw, FunctionModel) else "operator"
            out[name] = Action(
                name, category, raw.description, clauses, guard, effects, is_operator
            )
        return out

    def effects(
        self, owner: str, kind: str, raw: Mapping[str, object], path: PathKey
    ) -> tuple[Effect, ...]:
        out: list[Effect] = []
        for var_name, value in raw.items():
            vpath: PathKey = (*path, var_name)
            var = self.variables.get(var_name)
            if var is None:
                near = closest(var_name, self.variables)
                self.issue(
                    f"effect of {owner!r} sets unknown variable {var_name!r}",
                    vpath,
                    f"did you mean {near!r}?" if near else None,
                )
                continue
            controlled = var.role == "controlled"
            scope = self.scope(
                f"the effect of {kind} {owner!r} on {var_name!r}", allow_hidden=not controlled
            )
            if isinstance(value, str) and value.strip() == "any":
                if controlled:
                    self.issue(
                        f"controlled variable {var_name!r} needs a deterministic effect",
                        vpath,
                        "the loop must be able to compute it",
                    )
                    continue
                out.append(Effect(var_name, "any", (), "any"))
                continue
            if isinstance(value, BetweenModel | OneOfModel):
                if controlled:
                    self.issue(
                        f"controlled variable {var_name!r} needs a deterministic effect", vpath
                    )
                    continue
                if isinstance(value, BetweenModel):
                    if not var.type.numeric:
                        self.issue(
                            f"'between' needs a number variable, {var_name!r} is {var.type}", vpath
                        )
                        continue
                    items: Sequence[object] = value.between
                    ekind: Literal["between", "one_of"] = "between"
                else:
                    items, ekind = value.one_of, "one_of"
                typed_items = [
                    self.literal_or_expr(v, (*vpath, ekind, i), scope, var.type)
                    for i, v in enumerate(items)
                ]
                if all(t is not None for t in typed_items):
                    exprs = tuple(t for t in typed_items if t is not None)
                    text = f"{ekind}({', '.join(to_text(e) for e in exprs)})"
                    out.append(Effect(var_name, ekind, exprs, text))
                continue
            typed = self.literal_or_expr(value, vpath, scope, var.type)
            if typed is not None:
                out.append(Effect(var_name, "set", (typed,), to_text(typed)))
        return tuple(out)

    def literal_or_expr(self, value: object, path: PathKey, scope: Scope, t: Type) -> Expr | None:
        if isinstance(value, bool):
            if t.kind is not Kind.BOOL:
                self.issue(f"{value} is a boolean, but the variable is {t}", path)
                return None
            return Lit(value, type=BOOL)
        if isinstance(value, int | float):
            if isinstance(value, float) and not math.isfinite(value):
                self.issue(f"{value!r} is not a finite number", path)
                return None
            num = _number(value)
            if not t.numeric:
                self.issue(f"{value} is a number, but the variable is {t}", path)
                return None
            if t == INT and not isinstance(num, int):
                self.issue(f"{value} is not a whole number, but the variable is int", path)
                return None
            return Lit(num, type=INT if isinstance(num, int) else REAL)
        assert isinstance(value, str)
        if t.kind is Kind.ENUM and value.strip() in t.members:
            from medvla_safety.expr.nodes import EnumLit

            return EnumLit(value.strip(), type=t)
        return self.expr(value, path, scope, t)

    def compile_init(self) -> tuple[Clause, ...]:
        from medvla_safety.expr.nodes import EnumLit

        scope = self.scope("the initial condition")
        out = []
        for v in self.variables.values():
            if v.initial is None:
                continue
            value: Expr
            if v.type.kind is Kind.ENUM:
                value = EnumLit(str(v.initial), type=v.type)
            elif v.type.kind is Kind.BOOL:
                value = Lit(bool(v.initial), type=BOOL)
            else:
                num = _number(v.initial)
                value = Lit(num, type=INT if isinstance(num, int) else REAL)
            cond = Cmp("==", Var(v.name, type=v.type), value, type=BOOL)
            out.append(Clause(f"initial:{v.name}", cond, to_text(cond)))
        for i, text in enumerate(self.model.init):
            typed = self.expr(text, ("init", i), scope)
            if typed is not None:
                out.append(Clause(f"init[{i}]", typed, text.strip()))
        return tuple(out)

    def compile_environment(self) -> tuple[tuple[EnvRule, ...], tuple[Assumption, ...]]:
        rules: list[EnvRule] = []
        assumptions: list[Assumption] = []
        for v in self.variables.values():
            if v.measures is None or v.error_bound is None:
                continue
            target = self.variables[v.measures]
            err = Arith(
                "-",
                Var(v.name, type=v.type),
                Var(target.name, type=target.type),
                type=REAL if REAL in (v.type, target.type) else INT,
            )
            body: Expr = Cmp(
                "<=", Abs(err, type=err.type), Lit(v.error_bound, type=REAL), type=BOOL
            )
            if v.valid_when is not None:
                body = Implies(v.valid_when, body, type=BOOL)
            assumptions.append(
                Assumption(
                    f"perception:{v.name}", body, to_text(body), f"state.{v.name}.error_bound"
                )
            )
        seen: set[str] = set()
        for i, raw in enumerate(self.model.environment):
            path: PathKey = ("environment", i, "rule")
            if raw.id in seen:
                self.issue(f"environment rule id {raw.id!r} is used twice", ("environment", i))
            seen.add(raw.id)
            typed = self.expr(
                raw.rule, path, self.scope(f"environment rule {raw.id!r}", allow_next=True)
            )
            if typed is None:
                continue
            reads = state_vars(typed)
            bad = sorted(n for n, nxt in reads if nxt and self.variables[n].role == "controlled")
            if bad:
                self.issue(
                    f"environment rule {raw.id!r} constrains next({bad[0]}), a controlled "
                    "variable; controlled variables change only by function effects",
                    path,
                )
                continue
            transition = any(nxt for _, nxt in reads)
            rules.append(EnvRule(raw.id, raw.description, typed, raw.rule.strip(), transition))
            if not transition:
                assumptions.append(
                    Assumption(f"env:{raw.id}", typed, raw.rule.strip(), f"environment[{i}]")
                )
        return tuple(rules), tuple(assumptions)

    def compile_task(self) -> Task:
        raw = self.model.task
        self.function_ref(raw.halt, ("task", "halt"))
        self.function_ref(raw.goal, ("task", "goal"))
        faults: dict[str, frozenset[str]] = {}
        for kind, names in raw.faults.items():
            for i, name in enumerate(names):
                var = self.variables.get(name)
                if var is None:
                    near = closest(name, self.variables)
                    self.issue(
                        f"fault {kind!r} affects unknown variable {name!r}",
                        ("task", "faults", kind, i),
                        f"did you mean {near!r}?" if near else None,
                    )
                elif var.role != "observed":
                    self.issue(
                        f"fault {kind!r} affects {var.role} variable {name!r}",
                        ("task", "faults", kind, i),
                        "faults change what the plant measures: name observed variables",
                    )
            faults[kind] = frozenset(names)
        return Task(
            raw.halt, raw.goal, tuple(s.strip() for s in raw.instructions), MappingProxyType(faults)
        )

    def function_ref(self, name: str, path: PathKey, *, operator_ok: bool = False) -> bool:
        if name in self.functions:
            return True
        if operator_ok and name.startswith("operator:") and name[9:] in self.operator:
            return True
        pool = (
            [*self.functions, *(f"operator:{n}" for n in self.operator)]
            if operator_ok
            else list(self.functions)
        )
        near = closest(name, pool)
        self.issue(f"unknown function {name!r}", path, f"did you mean {near!r}?" if near else None)
        return False

    def int_bound(self, raw: object, path: PathKey) -> int | None:
        if raw is None:
            return None
        value = self.bound(raw, path)
        if value is None:
            return None
        if Fraction(value).denominator != 1 or value < 0:
            self.issue(f"{raw!r} must be a non-negative whole number", path)
            return None
        return int(value)

    def compile_properties(self) -> tuple[Property, ...]:
        out: list[Property] = []
        seen: set[str] = set()
        for i, raw in enumerate(self.model.properties):
            path: PathKey = ("properties", i)
            if raw.id in seen:
                self.issue(f"property id {raw.id!r} is used twice", (*path, "id"))
            seen.add(raw.id)
            ctx = f"property {raw.id!r}"
            common: dict[str, Any] = {
                "id": raw.id,
                "kind": raw.kind,
                "description": raw.description,
                "hazards": tuple(raw.hazards),
                "requirement": raw.requirement,
            }
            for h in raw.hazards:
                if self.model.hazards and h not in self.model.hazards:
                    near = closest(h, self.model.hazards)
                    self.issue(
                        f"unknown hazard {h!r}",
                        (*path, "hazards"),
                        f"did you mean {near!r}?" if near else None,
                    )
            prop = self.compile_property(raw, path, ctx, common)
            if prop is not None:
                out.append(prop)
        return tuple(out)

    def compile_property(
        self, raw: Any, path: PathKey, ctx: str, common: dict[str, Any]
    ) -> Property | None:
        scope = self.scope(ctx, allow_enabled=True)
        if isinstance(raw, InvariantProperty):
            cond = self.expr(raw.always, (*path, "always"), scope)
            return (
                None
                if cond is None
                else Property(condition=cond, texts={"always": raw.always}, **common)
            )
        if isinstance(raw, ActionProperty):
            ok = self.function_ref(raw.function, (*path, "function"))
            cond = self.expr(raw.only_if, (*path, "only_if"), scope)
            if not ok or cond is None:
                return None
            return Property(
                condition=cond, function=raw.function, texts={"only_if": raw.only_if}, **common
            )
        if isinstance(raw, AlwaysEnabledProperty):
            if not self.function_ref(raw.function, (*path, "function")):
                return None
            return Property(function=raw.function, **common)
        if isinstance(raw, LatchProperty):
            var = self.variables.get(raw.flag)
            if var is None or var.type != BOOL:
                self.issue(
                    f"latch flag {raw.flag!r} must be a boolean state variable", (*path, "flag")
                )
                return None
            oks = [self.function_ref(f, (*path, "allowed")) for f in raw.allowed]
            for c in raw.cleared_by:
                if c not in self.operator:
                    near = closest(c, self.operator)
                    self.issue(
                        f"cleared_by names unknown operator action {c!r}",
                        (*path, "cleared_by"),
                        f"did you mean {near!r}?" if near else None,
                    )
                    return None
            if not all(oks):
                return None
            return Property(
                flag=raw.flag,
                allowed=tuple(raw.allowed),
                cleared_by=tuple(raw.cleared_by),
                **common,
            )
        if isinstance(raw, LiveProperty):
            fns = tuple(raw.functions or self.functions)
            if not all(self.function_ref(f, (*path, "functions")) for f in fns):
                return None
            return Property(functions=fns, depth=raw.depth, **common)
        if isinstance(raw, ReachableProperty):
            cond = self.expr(raw.goal, (*path, "goal"), scope)
            return (
                None
                if cond is None
                else Property(condition=cond, depth=raw.depth, texts={"goal": raw.goal}, **common)
            )
        if isinstance(raw, TerminatesProperty):
            cond = self.expr(raw.terminal, (*path, "terminal"), scope)
            measure = self.expr(raw.measure, (*path, "measure"), self.scope(ctx), INT)
            within = self.int_bound(raw.within, (*path, "within"))
            if cond is None or measure is None:
                return None
            if measure.type != INT:
                self.issue("the termination measure must be an integer", (*path, "measure"))
                return None
            return Property(
                condition=cond,
                measure=measure,
                within=within,
                texts={"terminal": raw.terminal, "measure": raw.measure},
                **common,
            )
        assert isinstance(raw, StepProperty)
        if raw.function is not None and not self.function_ref(
            raw.function, (*path, "function"), operator_ok=True
        ):
            return None
        cond = self.expr(
            raw.relation,
            (*path, "relation"),
            self.scope(ctx, allow_enabled=True, allow_next=True),
        )
        return (
            None
            if cond is None
            else Property(
                condition=cond, function=raw.function, texts={"relation": raw.relation}, **common
            )
        )


def compile_spec(model: SpecModel, located: Located | None = None) -> Spec:
    """Check every expression of ``model`` and build the :class:`Spec`.

    Raises:
        SpecError: With every problem found, each located in the file when ``located`` is given.
    """
    return _Compiler(model, located).run()
