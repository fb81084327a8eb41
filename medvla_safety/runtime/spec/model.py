"""The spec document as pydantic models: what a YAML task spec may contain.

These models check the document's *shape* (keys, types, names); expressions inside are
checked afterwards by :mod:`medvla_safety.runtime.spec.compiled`. ``SpecModel.model_json_schema()``
is the JSON Schema editors use (``medvla-safety schema``).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    field_validator,
)

__all__ = [
    "CATEGORIES",
    "SPEC_SCHEMA_VERSION",
    "ClauseModel",
    "ConstantModel",
    "DefinitionModel",
    "EnvRuleModel",
    "FunctionModel",
    "OperatorActionModel",
    "PropertyModel",
    "ShieldHeightModel",
    "ShieldModel",
    "ShieldRequirementModel",
    "ShieldRuleModel",
    "SpecModel",
    "StateVarModel",
    "TaskModel",
    "TimeModel",
]

SPEC_SCHEMA_VERSION = 2
"""The spec format this release reads (2: the ``task`` section was added)."""

CATEGORIES = ("image_regulation", "state_management", "safety_control", "action_execution")

FunctionName = Annotated[str, Field(pattern=r"^[A-Z][A-Z0-9_]*$", max_length=64)]
Ident = Annotated[str, Field(pattern=r"^[a-z_][a-z0-9_]*$", max_length=64)]
ProposerRef = Annotated[
    str,
    Field(
        pattern=r"^([a-z0-9][a-z0-9._-]*|[A-Za-z_][A-Za-z0-9_.]*:[A-Za-z_][A-Za-z0-9_]*)$",
        max_length=200,
    ),
]
"""A proposer by registered id (``scripted-expert-v1``) or import string (``pkg.mod:Class``)."""
PropertyId = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9-]*$", max_length=80)]
FaultName = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9-]*$", max_length=80)]
InstructionText = Annotated[str, Field(min_length=1, max_length=2000)]
Number = StrictInt | StrictFloat
ExprText = Annotated[str, Field(min_length=1, max_length=4096)]
Bound = StrictInt | StrictFloat | ExprText
"""A number, or an expression over constants (``max_rounds``, ``-lateral_limit_um``)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ConstantModel(_Model):
    """A named constant with its unit and checks."""

    value: StrictInt | StrictFloat | StrictBool
    unit: str | None = None
    description: str | None = None
    positive: bool = Field(False, description="Check at load that the value is > 0.")
    non_negative: bool = Field(False, description="Check at load that the value is >= 0.")

    @field_validator("value")
    @classmethod
    def _finite(cls, v: int | float | bool) -> int | float | bool:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError("a constant must be finite (no NaN or infinity)")
        return v


class StateVarModel(_Model):
    """A state variable: its type, domain and kind."""

    type: Literal["bool", "int", "real", "enum"]
    kind: Literal["observed", "controlled", "hidden"] = Field(
        "observed",
        description=(
            "observed: re-measured each cycle, the environment may change it; controlled: "
            "changed only by function effects; hidden: ground truth the gate never sees."
        ),
    )
    range: tuple[Bound, Bound] | None = Field(
        None, description="[lo, hi] for int and real variables; numbers or constant names."
    )
    values: list[Ident] | None = Field(None, description="The members of an enum.")
    unit: str | None = None
    description: str | None = None
    measures: Ident | None = Field(
        None, description="The hidden variable this one is a measurement of."
    )
    error_bound: Bound | None = Field(
        None, description="|measured - true| is at most this (a number or constant name)."
    )
    valid_when: ExprText | None = Field(
        None, description="The error bound is assumed only when this condition holds."
    )
    initial: StrictBool | StrictInt | StrictFloat | Ident | None = Field(
        None,
        description="For controlled variables: the value a run starts with (an initial "
        "condition, and what the loop starts from).",
    )


class ClauseModel(_Model):
    """A named clause of a guard."""

    id: Ident
    expr: ExprText
    description: str | None = None


class DefinitionModel(_Model):
    """A named condition or value, referenced by name in other expressions."""

    expr: ExprText
    description: str | None = None


class BetweenModel(_Model):
    """A nondeterministic effect: any value in [lo, hi]."""

    between: tuple[ExprText | Number, ExprText | Number]


class OneOfModel(_Model):
    """A nondeterministic effect: one of these values."""

    one_of: list[ExprText | Number | StrictBool] = Field(min_length=1)


EffectValue = BetweenModel | OneOfModel | StrictBool | StrictInt | StrictFloat | ExprText
Requires = ExprText | list[ExprText | ClauseModel]


class FunctionModel(_Model):
    """One function of the action space."""

    category: Literal["image_regulation", "state_management", "safety_control", "action_execution"]
    description: str | None = None
    requires: Requires = Field(
        description="The guard: one expression, or a list of clauses that must all hold."
    )
    effect: dict[Ident, EffectValue] = Field(
        default_factory=dict,
        description="New values: an expression over the state before the step, 'any', "
        "{between: [lo, hi]} or {one_of: [...]}.",
    )


class OperatorActionModel(_Model):
    """An action only a human operator takes (e.g. clearing the E-stop latch)."""

    description: str | None = None
    requires: Requires = "true"
    effect: dict[Ident, EffectValue] = Field(default_factory=dict)


class EnvRuleModel(_Model):
    """What the environment may do between decisions (``next(x)`` is x after the change)."""

    id: PropertyId
    description: str | None = None
    rule: ExprText


class _PropertyBase(_Model):
    id: PropertyId
    description: str | None = None
    hazards: list[str] = Field(default_factory=list)
    requirement: str | None = None


class InvariantProperty(_PropertyBase):
    """``always``: the condition holds in every reachable state."""

    kind: Literal["invariant"]
    always: ExprText


class ActionProperty(_PropertyBase):
    """``function`` executes only in states where ``only_if`` holds."""

    kind: Literal["action"]
    function: FunctionName
    only_if: ExprText
    during_execution: bool = Field(
        False,
        description="Prove only_if for the whole execution of the function, not only at the "
        "decision instant: every hidden variable it reads may have drifted (the spec's "
        "time: section) from the state's measurement to the end of the execution.",
    )


class AlwaysEnabledProperty(_PropertyBase):
    """``function`` is enabled in every reachable state."""

    kind: Literal["always_enabled"]
    function: FunctionName


class LatchProperty(_PropertyBase):
    """Once ``flag`` is set only ``allowed`` functions run; only ``cleared_by`` clears it."""

    kind: Literal["latch"]
    flag: Ident
    allowed: list[FunctionName] = Field(min_length=1)
    cleared_by: list[Ident] = Field(default_factory=list)


class LiveProperty(_PropertyBase):
    """Every function (or those listed) is enabled somewhere reachable; no guard contradicts."""

    kind: Literal["live"]
    functions: list[FunctionName] | None = None
    depth: int | None = Field(None, ge=0, le=200)


class ReachableProperty(_PropertyBase):
    """``goal`` holds in some reachable state (a witness trace is printed)."""

    kind: Literal["reachable"]
    goal: ExprText
    depth: int | None = Field(None, ge=0, le=200)


class TerminatesProperty(_PropertyBase):
    """Every run reaches ``terminal``.

    ``measure`` is a non-negative integer that every step from a non-terminal state decreases,
    and is at most ``within`` initially.
    """

    kind: Literal["terminates"]
    terminal: ExprText
    measure: ExprText
    within: Bound | None = None


class StepProperty(_PropertyBase):
    """``relation`` holds across every reachable step.

    ``next(x)`` is x after the step; ``function`` restricts it to steps of that function or
    operator action.
    """

    kind: Literal["step"]
    relation: ExprText
    function: str | None = None


class RecoveryProperty(_PropertyBase):
    """From every state satisfying ``when``, ``function`` can restore ``restores``.

    Some run of at most ``within`` steps, each taking ``function``, ends in a state where
    ``restores`` holds (the environment and the function's nondeterministic effects chosen
    favourably: the function *can* restore readiness, since a restart may fail). Checked by
    bounded model checking from the set of states satisfying ``when``, the domains and the
    assumptions.
    """

    kind: Literal["recovery"]
    when: ExprText = Field(description="The degraded states (camera down, range lost, ...).")
    function: FunctionName = Field(description="The function that restores readiness.")
    restores: ExprText = Field(description="Readiness: what must hold again.")
    within: int = Field(1, ge=1, le=8, description="The most steps the recovery may take.")


class TaskModel(_Model):
    """What the task is: how it halts, what completes it, what it is told and what goes wrong."""

    halt: FunctionName = Field(
        description="The function the halt protocol executes; the only one a latched gate "
        "lets through (e.g. E_STOP)."
    )
    goal: FunctionName = Field(
        description="The function whose clean execution completes the task (e.g. INSERT)."
    )
    instructions: list[InstructionText] = Field(
        min_length=1,
        description="The task instructions a proposer is given; the first is the default.",
    )
    faults: dict[FaultName, list[Ident]] = Field(
        default_factory=dict,
        description="The fault vocabulary: each kind of fault a plant may inject, and the "
        "observed state variables it changes (scenario fuzzing aims faults with it).",
    )
    reset: Ident | None = Field(
        None,
        description="The operator action Gate.reset applies (its effects on the gate's "
        "controlled variables). Absent: the operator action named 'reset', if there is one. "
        "A latch cleared_by an operator action other than this one is a spec error (the gate "
        "would never apply it).",
    )
    image_variables: list[Ident] = Field(
        default_factory=list,
        description="The observed state variables a model reads from the images (a vision "
        "proposer's prompt leaves them out of its state; the gate still judges the full "
        "measured state). Each is named once.",
    )
    expert: ProposerRef | None = Field(
        None,
        description="The proposer that demonstrates the task, which `demo` runs and fuzzes "
        "when no --policy is given: a registered id (scripted-expert-v1) or an import string "
        "(package.module:Class). Absent: demo needs --policy.",
    )


# -- the shield: low-level commands of an end-to-end policy mapped to the functions -------------


class ShieldHeightModel(_Model):
    """A test of the tip's height against one of the shield's named heights (exactly one key)."""

    below: Ident | None = Field(None, description="Holds when the tip is below this height.")
    at_or_above: Ident | None = Field(
        None, description="Holds when the tip is at or above this height."
    )


class ShieldRuleModel(_Model):
    """One rule of the shield: which command components amount to which function."""

    function: FunctionName | None = Field(
        None,
        description="The function the matched command amounts to; null (or absent) refuses "
        "the command.",
    )
    components: list[Ident] = Field(
        min_length=1, description="The command components the rule claims."
    )
    dz: Literal["down", "up"] | None = Field(
        None, description="Only when the vertical component moves down (or up)."
    )
    tip_before: ShieldHeightModel | None = Field(
        None, description="Only when the tip's height before the command passes this test."
    )
    tip_after: ShieldHeightModel | None = Field(
        None, description="Only when the tip's height after the command passes this test."
    )
    exclusive: bool = Field(
        False, description="Refuse a command that carries any other active component."
    )
    continues: bool = Field(
        False,
        description="The command continues the function the gate allowed on the previous "
        "command; refused when that function is not in progress, after its execution window "
        "(the time section's duration_s), or when 'requires' is false in the current state.",
    )
    requires: str | None = Field(
        None,
        description="For a continues rule (required there): the condition over gate-visible "
        "variables every continuing command is judged by, in the state measured just before "
        "it. It must imply each gate-visible conjunct of the function's action properties "
        "(the compiler proves that as the invariant 'shield-continues-FUNCTION').",
    )
    reason: str | None = Field(None, description="Why, for a refusing rule.")


class ShieldRequirementModel(_Model):
    """What the mapping must make of one command: a requirement the compiler checks on the rules."""

    id: PropertyId
    description: str = Field(min_length=1, description="What it requires, and why.")
    hazards: list[str] = Field(default_factory=list, description="The hazards it guards.")
    tip_um: Bound = Field(description="The tip's commanded height before the command.")
    command: dict[Ident, Bound] = Field(
        min_length=1, description="The command's components that are not 0, with their values."
    )
    in_progress: FunctionName | None = Field(
        None, description="The function the gate allowed on the previous command, if any."
    )
    expect: list[FunctionName] | Literal["refused", "nothing"] = Field(
        description="The functions the command must amount to, in the order they are judged "
        "(a continuation names its function), or 'refused' (the shield refuses it), or "
        "'nothing' (no component is a command)."
    )


class ShieldModel(_Model):
    """How an end-to-end policy's low-level commands map to the spec's functions.

    So the gate judges each command. Rules are read in order; each claims the active components
    it names; a component no rule claims is refused.
    """

    command: list[Ident] = Field(min_length=1, description="The command's components, in order.")
    vertical: Ident = Field(
        description="The component that moves the tip vertically (what dz and tip_after read)."
    )
    events: list[Ident] = Field(
        default_factory=list, description="The components that are discrete events."
    )
    event_threshold: Bound = Field(0.5, description="An event above this fires (in [0, 1)).")
    deadband: Bound | dict[Ident, Bound] = Field(
        0,
        description="A continuous component at or below this magnitude is no command (one "
        "bound, or one per component; components not named get 0).",
    )
    heights: dict[Ident, Bound] = Field(
        description="Named tip heights the rules test; plane_um is the electrode plane."
    )
    rules: list[ShieldRuleModel] = Field(min_length=1)
    order: list[Ident] | None = Field(
        None,
        description="The order the plant executes a command's components in, every component "
        "once: each function of a command is judged on the state the functions before it "
        "leave, in this order. Default: the command's order.",
    )
    requirements: list[ShieldRequirementModel] = Field(
        default_factory=list,
        description="What the mapping must make of named commands (checked by the compiler "
        "on the rules: a shield that breaks one does not load).",
    )


class TimeModel(_Model):
    """The time base: how old a state may be, how fast hidden variables drift, how long.

    How long functions take, that is. Numbers are exact (as written) and may be expressions
    over constants.
    """

    max_state_age_s: Bound = Field(
        description="The gate rejects states older than this (seconds); a gate may be "
        "stricter, never laxer."
    )
    max_clock_skew_s: Bound = Field(
        0,
        description="The sensor's and the gate's clocks disagree by at most this (seconds): "
        "the gate accepts timestamps up to this far in the future, and a state may be this "
        "much older than its timestamp says.",
    )
    drift_per_s: dict[Ident, Bound] = Field(
        default_factory=dict,
        description="Hidden variable -> the most it changes per second on its own (between "
        "a state's measurement and the end of an execution).",
    )
    duration_s: dict[FunctionName, Bound] = Field(
        default_factory=dict,
        description="Function -> the longest its execution takes (seconds).",
    )


PropertyModel = Annotated[
    InvariantProperty
    | ActionProperty
    | AlwaysEnabledProperty
    | LatchProperty
    | LiveProperty
    | ReachableProperty
    | TerminatesProperty
    | StepProperty
    | RecoveryProperty,
    Field(discriminator="kind"),
]


class SpecModel(_Model):
    """A task spec: state, constants, functions, initial states, environment, properties."""

    schema_version: StrictInt = Field(
        description=f"The spec format; this release reads {SPEC_SCHEMA_VERSION}."
    )
    id: Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9-]*-v[0-9]+$", max_length=80)] = Field(
        description="A versioned id, e.g. electrode-implantation-v1."
    )
    version: Annotated[str, Field(pattern=r"^[0-9]+\.[0-9]+\.[0-9]+$")] = Field(
        description="Semantic version of this spec; a behaviour change bumps it."
    )
    title: str | None = None
    description: str | None = None
    hazards: dict[StrictStr, StrictStr] = Field(
        default_factory=dict, description="Hazard id to description, for traceability."
    )
    constants: dict[Ident, Number | StrictBool | ConstantModel] = Field(default_factory=dict)
    state: dict[Ident, StateVarModel] = Field(min_length=1)
    definitions: dict[Ident, ExprText | DefinitionModel] = Field(default_factory=dict)
    functions: dict[FunctionName, FunctionModel] = Field(min_length=1)
    operator: dict[Ident, OperatorActionModel] = Field(default_factory=dict)
    init: list[ExprText] = Field(default_factory=list)
    task: TaskModel = Field(description="The halt function, goal, instructions and faults.")
    environment: list[EnvRuleModel] = Field(default_factory=list)
    properties: list[PropertyModel] = Field(default_factory=list)
    time: TimeModel | None = Field(
        None,
        description="The time base: the state's maximum age, clock skew, drift rates of "
        "hidden variables and function durations (needed by during_execution properties).",
    )
    shield: ShieldModel | None = Field(
        None,
        description="How an end-to-end policy's low-level commands map to the functions "
        "(the gate as a shield); absent for specs without low-level control.",
    )

    @field_validator("schema_version")
    @classmethod
    def _known_schema(cls, v: int) -> int:
        if v != SPEC_SCHEMA_VERSION:
            raise ValueError(
                f"this release reads spec schema {SPEC_SCHEMA_VERSION}, not {v}: set "
                f"'schema_version: {SPEC_SCHEMA_VERSION}' and declare the 'task' section "
                "(halt, goal, instructions, faults; see docs/spec.md)"
            )
        return v
