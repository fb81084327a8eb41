"""The checked spec: typed guards, effects, environment rules and properties.

:func:`~medvla_safety.runtime.spec.compiler.compile_spec` turns a
:class:`~medvla_safety.runtime.spec.model.SpecModel` (the document's shape) into a :class:`Spec`
whose
every expression is typed, with all problems reported at once, each located in the spec file.
The same typed expressions feed the prover (Z3), the runtime gate (compiled Python) and
reports (text). This module holds the records and the canonical hash; the compiler is
:mod:`medvla_safety.runtime.spec.compiler`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from typing import Any, Literal

from medvla_safety import canonical
from medvla_safety.runtime.expr.check import VarInfo
from medvla_safety.runtime.expr.compile import (
    CompiledPredicate,
    compile_allowed,
    compile_predicate,
    compile_value,
)
from medvla_safety.runtime.expr.nodes import Const, Def, Expr, Kind, Type
from medvla_safety.runtime.expr.text import format_value
from medvla_safety.runtime.spec.model import SpecModel
from medvla_safety.runtime.spec.ref import SpecRef
from medvla_safety.runtime.spec.shield import Shield
from medvla_safety.runtime.spec.task import Task

__all__ = [
    "Assumption",
    "Clause",
    "Effect",
    "EnvRule",
    "Function",
    "Property",
    "Spec",
    "Timing",
    "Variable",
]

VarKind = Literal["observed", "controlled", "hidden"]
MAX_INT_MAGNITUDE = 2**53


@dataclass(frozen=True)
class Variable:
    """A state variable of the spec."""

    name: str
    type: Type
    kind: VarKind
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
        return VarInfo(self.name, self.type, self.kind, self.lo, self.hi)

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
class Function:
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
    restores: Expr | None = None
    """``recovery``: the readiness the function restores (``condition`` holds ``when``)."""
    during_execution: bool = False


@dataclass(frozen=True)
class Timing:
    """The spec's time base (its ``time:`` section), every number exact (seconds).

    Attributes:
        max_state_age_s: The gate rejects states older than this.
        max_clock_skew_s: The clocks disagree by at most this: the gate accepts timestamps
            this far in the future, and a state may be this much older than it says.
        drift_per_s: Hidden variable -> the most it changes per second on its own.
        duration_s: Function -> the longest its execution takes.
    """

    max_state_age_s: Fraction
    max_clock_skew_s: Fraction
    drift_per_s: Mapping[str, Fraction]
    duration_s: Mapping[str, Fraction]

    def window_s(self, function: str) -> Fraction:
        """The longest time from a state's measurement to the end of ``function``'s execution.

        The state's age as the gate sees it, plus the clock skew, plus the execution.
        """
        return self.max_state_age_s + self.max_clock_skew_s + self.duration_s[function]


class Spec:
    """A checked task spec. Build one with :func:`medvla_safety.runtime.spec.load_spec`.

    Attributes:
        id: The versioned id (``electrode-implantation-v1``).
        version: The semantic version.
        sha256: Hash of the canonical document; certificates and audit records name it.
        task: The halt function, goal, instructions and fault vocabulary.
        shield: How an end-to-end policy's low-level commands map to the functions (None
            when the spec has no ``shield`` section).
        variables: State variables in declaration order.
        functions: The action space in declaration order.
        operator: Operator-only actions (e.g. clearing the E-stop latch).
        timing: The time base (the ``time:`` section), or None when the spec has none.
    """

    def __init__(
        self,
        model: SpecModel,
        file: str | None,
        constants: dict[str, Const],
        variables: dict[str, Variable],
        definitions: dict[str, Def],
        functions: dict[str, Function],
        operator: dict[str, Function],
        init: tuple[Clause, ...],
        environment: tuple[EnvRule, ...],
        assumptions: tuple[Assumption, ...],
        properties: tuple[Property, ...],
        task: Task,
        numerals: Mapping[tuple[str | int, ...], Fraction] | None = None,
        timing: Timing | None = None,
        *,
        shield: Shield | None = None,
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
        self.numerals = dict(numerals or {})
        self.shield = shield
        self.timing = timing
        self.sha256 = canonical_hash(model, self.numerals)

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
    def actions(self) -> tuple[Function, ...]:
        """Functions then operator actions."""
        return (*self.functions.values(), *self.operator.values())

    @cached_property
    def gate_variables(self) -> tuple[Variable, ...]:
        """The variables the gate reads: observed and controlled, never hidden."""
        return tuple(v for v in self.variables.values() if v.kind != "hidden")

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
                if e.kind == "set" and self.variables[e.var].kind == "controlled"
            )
            out[action.label] = sets
        return out

    def allowed(self, state: Mapping[str, Any]) -> frozenset[str]:
        """F(s): the functions whose guards hold in ``state`` (a validated state).

        Example:
            >>> from medvla_safety.runtime.spec import load_spec
            >>> spec = load_spec("electrode-implantation-v1")
            >>> "E_STOP" in spec.allowed(spec.example_state())
            True
        """
        return self.compiled_allowed(state)

    @cached_property
    def compiled_allowed(self) -> Callable[[Mapping[str, Any]], frozenset[str]]:
        """:meth:`allowed` as one generated function (every guard's code, in one call)."""
        return compile_allowed({n: a.guard for n, a in self.functions.items()})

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


def _canonical_doc(
    model: SpecModel, numerals: Mapping[tuple[str | int, ...], Fraction] | None
) -> dict[str, Any]:
    doc = model.model_dump(mode="json")
    if doc.get("shield") is None:
        doc.pop("shield", None)  # an optional section left out: the hash it had before
    # the time base is optional: a spec without it hashes as it did before it existed
    if doc.get("time") is None:
        doc.pop("time", None)
    # task.reset is optional: a spec that leaves it out hashes as it did before it existed
    task = doc.get("task")
    if isinstance(task, dict) and task.get("reset") is None:
        task.pop("reset", None)
    # so is task.image_variables (empty: left out), and task.expert
    if isinstance(task, dict) and not task.get("image_variables"):
        task.pop("image_variables", None)
    if isinstance(task, dict) and task.get("expert") is None:
        task.pop("expert", None)
    for prop in doc.get("properties", ()):
        if prop.get("kind") == "action" and not prop.get("during_execution"):
            prop.pop("during_execution", None)
    if numerals:
        # The dump holds the float nearest each numeral; the exact ones the file wrote join it
        # under a key no valid document has, so specs that differ only there hash apart.
        doc["$exact_numerals"] = {
            _path_text(p): str(v) for p, v in sorted(numerals.items(), key=str)
        }
    return doc


def _path_text(path: tuple[str | int, ...]) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)


def canonical_json(
    model: SpecModel, numerals: Mapping[tuple[str | int, ...], Fraction] | None = None
) -> str:
    """The spec document in the canonical JSON form (:mod:`medvla_safety.canonical`).

    ``numerals`` are the exact values of numerals no float equals (the loader's
    ``Located.numerals``); they are part of the form, since the dump holds only floats.
    """
    return canonical.canonical_json(_canonical_doc(model, numerals))


def canonical_hash(
    model: SpecModel, numerals: Mapping[tuple[str | int, ...], Fraction] | None = None
) -> str:
    """sha256 of :func:`canonical_json`: formatting and comments do not change it."""
    return canonical.canonical_sha256(_canonical_doc(model, numerals))
