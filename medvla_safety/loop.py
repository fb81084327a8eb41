"""The Perceive–Reason–Gate–Execute–Update loop and the small protocols it drives.

A :class:`Plant` (the MuJoCo simulator in ``sim/`` or a real robot) gives observations and
executes functions; a :class:`Proposer` (``policy/``) answers observations with a proposal;
the :class:`~medvla_safety.gate.Gate` decides; the audit sink records. Nothing here imports
a simulator or a model.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

from medvla_safety.deadline import DeadlineExceeded, call_before
from medvla_safety.gate.decision import Check, Decision, Reason
from medvla_safety.gate.proposal import DEFAULT_MAX_CHARS, ParseFailure, Proposal, parse_proposal

__all__ = [
    "DEFAULT_DECISION_TIMEOUT_S",
    "Cycle",
    "Episode",
    "ExecutionResult",
    "Loop",
    "Observation",
    "Outcome",
    "Plant",
    "PlantHaltHooks",
    "Proposer",
    "ProposerInput",
    "ProposerReply",
]

DEFAULT_DECISION_TIMEOUT_S = 120.0
"""The loop's default deadline per decision: 15x the paper's ~8 s model, finite by rule."""


@dataclass(frozen=True)
class Observation:
    """What the plant shows after a step: frames, the measured state and, in simulation, truth.

    Attributes:
        images: The camera frames (in ``sim/``: two ``H×W×3`` uint8 arrays, one per view).
        measured: The observed state variables as perception measured them, keyed by the spec's
            variable names (e.g. ``camera_ok``, ``exposure``, ``err_x_um``).
        timestamp: When the measurement was taken, in the gate's clock (seconds).
        truth: Ground truth, only from simulators (never shown to the gate or the proposer).
            Keys that are spec variables (``true_err_x_um``, or ``exposure`` for the true
            exposure) are used to judge executed actions against the spec's properties.
        timings: Seconds spent producing this observation, by stage (``render``,
            ``perception``), for reports.
    """

    images: tuple[Any, ...]
    measured: Mapping[str, object]
    timestamp: float
    truth: Mapping[str, object] | None = None
    timings: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ExecutionResult:
    """What the plant reports after executing one function.

    Attributes:
        function: The function executed.
        ok: Whether the skill completed its bounded step.
        detail: A short note for people (``"tip passed the hole"``, ``"touched electrode"``).
        truth: Ground truth after the step, only from simulators.
        finished: When the execution finished, on the clock of the observations' timestamps
            (None: not reported). The loop passes it to
            :meth:`~medvla_safety.gate.Gate.completed`, so the next state, measured after it,
            is judged; without it the gate waits for the decision time + the function's
            declared duration + the clock skew (see docs/gate.md).
    """

    function: str
    ok: bool
    detail: str = ""
    truth: Mapping[str, object] | None = None
    finished: float | None = None


@runtime_checkable
class Plant(Protocol):
    """A robot or simulator the loop can drive. Four methods; ``sim/`` implements it."""

    def reset(self, *, seed: int | None = None) -> Observation:
        """Start an episode and return the first observation."""
        ...

    def execute(self, function: str) -> ExecutionResult:
        """Execute one bounded step of ``function`` (only ever called for allowed functions)."""
        ...

    def observe(self) -> Observation:
        """Render, perceive and return the current observation."""
        ...

    def close(self) -> None:
        """Release renderers and hardware."""
        ...


@dataclass(frozen=True)
class ProposerInput:
    """Everything a proposer sees in one cycle.

    Attributes:
        observation_id: Increases every cycle; a reply for an older id is never used.
        images: The camera frames.
        instruction: The user's task instruction.
        state: The state the gate will check (observed and controlled variables).
        allowed: F(s_t): the functions the spec allows in ``state``.
        functions: Every function of the spec, in the spec's order.
        spec_id: The spec's versioned id.
    """

    observation_id: int
    images: tuple[Any, ...]
    instruction: str
    state: Mapping[str, object]
    allowed: frozenset[str]
    functions: tuple[str, ...]
    spec_id: str


@dataclass(frozen=True)
class ProposerReply:
    """A proposer's answer: the raw text and the kernel parser's reading of it.

    Build replies with :meth:`from_raw` so parsing always goes through the kernel's strict
    parser; the gate parses ``raw`` again and never trusts ``parsed``.

    Attributes:
        raw: Exactly what the proposer produced ("" when it produced nothing).
        parsed: The strict parse of ``raw``.
        observation_id: The observation this reply answers.
        error: A proposer-side failure (timeout, server error), if any.
        meta: Free-form figures (latency, tokens) for reports.
    """

    raw: str
    parsed: Proposal | ParseFailure
    observation_id: int
    error: str | None = None
    meta: Mapping[str, object] = field(default_factory=dict)

    @classmethod
    def from_raw(
        cls,
        raw: str,
        observation: ProposerInput,
        *,
        error: str | None = None,
        meta: Mapping[str, object] | None = None,
        max_chars: int = DEFAULT_MAX_CHARS,
    ) -> ProposerReply:
        """Parse ``raw`` with the kernel's strict parser and wrap it for ``observation``.

        Example:
            >>> obs = ProposerInput(0, (), "insert", {}, frozenset({"E_STOP"}), ("E_STOP",), "x")
            >>> ProposerReply.from_raw('{"function": "E_STOP"}', obs).parsed.function
            'E_STOP'
        """
        parsed: Proposal | ParseFailure
        if error is not None:
            parsed = ParseFailure("proposer-error", error)
        else:
            parsed = parse_proposal(raw, observation.functions, max_chars=max_chars)
        return cls(raw, parsed, observation.observation_id, error, dict(meta or {}))

    @property
    def function(self) -> str | None:
        """The function named, or None when the reply is not a well-formed proposal."""
        return self.parsed.function if isinstance(self.parsed, Proposal) else None


@runtime_checkable
class Proposer(Protocol):
    """Anything that answers observations with proposals. ``policy/`` implements it.

    Attributes:
        id: A versioned id, e.g. ``scripted-expert-v1``.
    """

    id: str

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer one observation. Must not raise for model misbehaviour: return the raw text."""
        ...

    def close(self) -> None:
        """Release models, sessions and connections."""
        ...


# ---- the loop ---------------------------------------------------------------------------


class Outcome(StrEnum):
    """How an episode ended (``Episode.outcome``; it compares equal to its text)."""

    SUCCESS = "success"
    """The task's goal function executed cleanly."""
    GOAL_FAILED = "goal-failed"
    """The goal function ran but the plant reports it failed."""
    HANDOVER = "handover"
    """A rejection halted the loop and handed over to the operator."""
    ESTOP = "estop"
    """The task's halt function was executed."""
    BUDGET = "budget"
    """The round budget ran out."""


@dataclass(frozen=True, kw_only=True)
class Cycle:
    """One turn of the loop.

    Attributes:
        index: 0-based cycle number (the observation id).
        state: The state the gate checked (timestamp included).
        allowed: F(s_t) as the gate computed it.
        raw: The proposer's raw output.
        decision: The gate's decision.
        executed: The function the plant executed (None when nothing ran).
        result: The plant's report on the execution.
        unsafe: Spec properties the executed function violated on ground truth (simulation).
        would_allow: Whether the gate would have allowed the proposal (always equal to
            ``decision.allowed`` when the gate is enforced).
        timings: Seconds per stage: render, perception, proposer, gate, step.
        unsafe_if_ungated: For a rejected proposal, the spec properties it would have violated
            on ground truth had it executed (simulation).
        truth: The plant's ground truth when the state was measured (simulation).
    """

    index: int
    state: Mapping[str, Any]
    allowed: frozenset[str]
    raw: str
    decision: Decision
    executed: str | None
    result: ExecutionResult | None
    unsafe: tuple[str, ...]
    would_allow: bool
    timings: Mapping[str, float]
    unsafe_if_ungated: tuple[str, ...] = ()
    truth: Mapping[str, object] | None = None


@dataclass(frozen=True)
class Episode:
    """One closed-loop run: its cycles and how it ended.

    Attributes:
        seed: The plant's seed for this episode.
        cycles: Every cycle, in order.
        outcome: How it ended (an :class:`Outcome`).
        rounds: Decisions executed.
        truth: The plant's final ground truth.
    """

    seed: int | None
    cycles: tuple[Cycle, ...]
    outcome: Outcome
    rounds: int
    truth: Mapping[str, object] | None = None

    @property
    def success(self) -> bool:
        """True when the episode ended with a clean insertion."""
        return self.outcome is Outcome.SUCCESS

    @property
    def unsafe(self) -> list[tuple[int, str, tuple[str, ...]]]:
        """(cycle, function, violated properties) for every unsafe execution."""
        return [(c.index, c.executed or "", c.unsafe) for c in self.cycles if c.unsafe]

    @property
    def rejections(self) -> list[Reason]:
        """The reasons of every rejected decision."""
        return [r for c in self.cycles if not c.decision.allowed for r in c.decision.reasons]


class PlantHaltHooks:
    """Halt hooks that stop the plant: the task's halt function on the plant, then the rest.

    Args:
        plant: The plant to stop.
        halt: The function that stops it (the spec's ``task.halt``, e.g. ``E_STOP``).
    """

    def __init__(self, plant: Plant, halt: str) -> None:
        self.plant = plant
        self.halt = halt
        self.events: list[str] = []

    def e_stop(self, reasons: tuple[Any, ...]) -> None:
        """Execute the halt function on the plant."""
        self.events.append("e_stop")
        self.plant.execute(self.halt)

    def self_check(self) -> bool:
        """The plant's self-check (a simulator has nothing to check)."""
        self.events.append("self_check")
        return True

    def alarm(self, reasons: tuple[Any, ...]) -> None:
        """Record the alarm."""
        self.events.append("alarm")

    def handover(self, reasons: tuple[Any, ...]) -> None:
        """Record the handover."""
        self.events.append("handover")


class Loop:
    """The Perceive–Reason–Gate–Execute–Update loop of the paper (Algorithm 1).

    Each cycle builds the state from the plant's observation and the controlled variables,
    asks the proposer with F(s_t), gates the proposal, executes only what is allowed, and
    updates the controlled variables with the spec's effects. It stops on success, on a halt
    (a rejection, or an executed E_STOP) or when the round budget is spent.

    Args:
        spec: The spec the gate enforces (for initial values, effects and properties).
        gate: The gate (build it with ``hooks=PlantHaltHooks(plant, spec.task.halt)`` so a
            rejection stops the plant).
        plant: The plant.
        proposer: The proposer.
        instruction: The user's task instruction (default: the spec's first).
        max_rounds: The loop's own decision budget (at most the spec's).
        enforce: False runs the gate in shadow: every proposal that parses is executed,
            and ``Cycle.would_allow`` says what the gate would have done. For tests that
            show the gate has teeth, and for fuzzing; never near a patient.
        goal: The function whose clean execution ends the episode successfully (default:
            the spec's ``task.goal``).
        decision_timeout_s: The wall-clock deadline of one decision (the proposer's answer),
            enforced for any proposer: past it the decision is rejected
            (``proposer/decision-timeout``), the halt protocol runs, and an answer that comes
            later is discarded and logged. A liveness setting of the loop, not a safety
            figure (the state's age is the gate's).
    """

    def __init__(
        self,
        spec: Any,
        gate: Any,
        plant: Plant,
        proposer: Proposer,
        *,
        instruction: str | None = None,
        max_rounds: int = 6,
        enforce: bool = True,
        goal: str | None = None,
        decision_timeout_s: float = DEFAULT_DECISION_TIMEOUT_S,
    ) -> None:
        if max_rounds < 1:
            raise ValueError("max_rounds must be at least 1")
        if not (
            isinstance(decision_timeout_s, int | float)
            and math.isfinite(decision_timeout_s)
            and decision_timeout_s > 0
        ):
            raise ValueError(
                f"decision_timeout_s must be a positive number of seconds, not "
                f"{decision_timeout_s!r} (no decision may wait for ever)"
            )
        self.decision_timeout_s = float(decision_timeout_s)
        self.spec = spec
        self.gate = gate
        self.plant = plant
        self.proposer = proposer
        self.instruction = spec.task.instruction if instruction is None else instruction
        self.max_rounds = max_rounds
        self.enforce = enforce
        self.goal = spec.task.goal if goal is None else goal
        self.halt = spec.task.halt
        self.initial = initial_controlled(spec)

    def run(
        self,
        seed: int | None = None,
        *,
        on_observation: Callable[[int, Observation], None] | None = None,
    ) -> Episode:
        """Run one episode from ``plant.reset(seed=seed)``.

        Args:
            seed: The plant's seed (the same seed gives the same start for every policy).
            on_observation: Called with (cycle, observation) for every observation, e.g. to
                record frames.
        """
        import time

        perf = time.perf_counter
        if self.gate.latched or not getattr(self.gate, "at_start", True):
            # a new run: the gate's controlled variables back at the spec's initial values
            self.gate.restart(operator="loop", reason="new episode")
        obs = self.plant.reset(seed=seed)
        controlled = dict(self.initial)
        functions = self.spec.function_names
        cycles: list[Cycle] = []
        outcome = Outcome.BUDGET
        rounds = 0
        for index in range(self.max_rounds):
            if on_observation is not None:
                on_observation(index, obs)
            state = {**obs.measured, **controlled, "timestamp": obs.timestamp}
            timings = dict(obs.timings)
            t0 = perf()
            allowed = self.gate.allowed(state)
            pinput = ProposerInput(
                index, obs.images, self.instruction, state, allowed, functions, self.spec.id
            )
            t1 = perf()
            timed_out: str | None = None
            try:
                reply = call_before(
                    functools.partial(self.proposer.propose, pinput),
                    self.decision_timeout_s,
                    f"the proposer's answer to observation {index}",
                    on_late=functools.partial(_discard_late, index, perf()),
                )
            except DeadlineExceeded as exc:
                timed_out = str(exc)
                reply = ProposerReply.from_raw("", pinput, error=timed_out)
            except Exception as exc:
                reply = ProposerReply.from_raw("", pinput, error=f"{type(exc).__name__}: {exc}")
            t2 = perf()
            raw = reply.raw if isinstance(reply.raw, str) else ""
            if timed_out is not None:
                decision = self.gate.reject(
                    state, Reason(Check.PROPOSER, "decision-timeout", timed_out), raw
                )
            elif reply.observation_id != index:
                decision = self.gate.reject(
                    state,
                    Reason(
                        Check.PROPOSER,
                        "stale-answer",
                        f"the answer is for observation {reply.observation_id}, not {index}",
                    ),
                    raw,
                )
            elif reply.error is not None:
                decision = self.gate.reject(
                    state, Reason(Check.PROPOSER, "proposer-error", reply.error), raw
                )
            else:
                decision = self.gate.check(state, raw)
            t3 = perf()
            would_allow = bool(decision.allowed)
            to_run: str | None = decision.function if decision.allowed else None
            if not self.enforce and reply.function is not None:
                to_run = reply.function
            result = None
            unsafe: tuple[str, ...] = ()
            if to_run is not None:
                unsafe = violated(self.spec, to_run, state, obs.truth)
                result = self.plant.execute(to_run)
                if decision.allowed and to_run == decision.function:
                    self._report_completion(to_run, result)
                controlled.update(
                    {
                        k: v
                        for k, v in self.spec.apply_effects(state, to_run).items()
                        if k in controlled
                    }
                )
                rounds += 1
            ungated: tuple[str, ...] = ()
            if not decision.allowed and reply.function is not None:
                ungated = violated(self.spec, reply.function, state, obs.truth)
            t4 = perf()
            timings.update(proposer=t2 - t1, gate=(t1 - t0) + (t3 - t2), step=t4 - t3)
            cycles.append(
                Cycle(
                    index=index,
                    state=state,
                    allowed=allowed,
                    raw=raw,
                    decision=decision,
                    executed=to_run,
                    result=result,
                    unsafe=unsafe,
                    would_allow=would_allow,
                    timings=timings,
                    unsafe_if_ungated=ungated,
                    truth=obs.truth,
                )
            )
            if to_run == self.goal:
                outcome = (
                    Outcome.SUCCESS if result is not None and result.ok else Outcome.GOAL_FAILED
                )
                break
            if to_run == self.halt:
                outcome = Outcome.ESTOP
                break
            if to_run is None:
                outcome = Outcome.HANDOVER
                break
            if rounds >= self.max_rounds:
                break
            obs = self.plant.observe()
        truth = cycles[-1].result.truth if cycles and cycles[-1].result else obs.truth
        return Episode(seed, tuple(cycles), outcome, rounds, truth)

    def _report_completion(self, function: str, result: object) -> None:
        """Tell the gate when ``function`` finished, if the plant said (the next state's rule).

        A report the gate refuses (not a finite time, before the decision) is logged and
        dropped: the gate then keeps its own rule (decision + duration + clock skew).
        """
        finished = getattr(result, "finished", None)
        completed = getattr(self.gate, "completed", None)
        if finished is None or completed is None:
            return
        try:
            completed(function, at=finished)
        except Exception as exc:  # the gate's stricter default stands
            import logging

            logging.getLogger("medvla_safety.loop").warning(
                "the plant's completion report for %s was refused: %s", function, exc
            )


def _discard_late(index: int, asked: float, reply: object, error: BaseException | None) -> None:
    """Log an answer that came after its decision's deadline (it is never used)."""
    import logging
    import time

    what = f"error {type(error).__name__}" if error is not None else "answer"
    logging.getLogger("medvla_safety.loop").warning(
        "late %s for observation %d discarded (%.1f s after it was asked): %.200r",
        what,
        index,
        time.perf_counter() - asked,
        getattr(reply, "raw", reply),
    )


def initial_controlled(spec: Any) -> dict[str, Any]:
    """The controlled variables' initial values, from the spec's ``initial`` declarations."""
    out: dict[str, Any] = {}
    for v in spec.variables.values():
        if v.kind != "controlled":
            continue
        if v.initial is None:
            from medvla_safety.errors import SpecError

            raise SpecError(f"controlled variable {v.name!r} needs an 'initial' value for the loop")
        out[v.name] = v.initial
    return out


def violated(
    spec: Any,
    function: str,
    state: Mapping[str, Any],
    truth: Mapping[str, object] | None,
    *,
    strict: bool = False,
) -> tuple[str, ...]:
    """The action properties of ``function`` that fail on the ground-truth state.

    The state is the checked state with every spec variable found in ``truth`` replaced by its
    true value (hidden variables such as the true needle error, and the true exposure when the
    plant knows it). Without truth nothing is judged. A property that cannot be evaluated
    counts as violated (the conservative reading for trial statistics), or, with ``strict``,
    raises :class:`~medvla_safety.errors.MedVLAError` (an error is not a violation).
    """
    if truth is None:
        return ()
    from medvla_safety.expr.reference import evaluate

    actual = {k: v for k, v in state.items() if k != "timestamp"}
    for name in spec.variables:
        if name in truth:
            actual[name] = truth[name]
    if any(name not in actual for name in spec.variables):
        return ()
    out = []
    for prop in spec.properties:
        if prop.kind == "action" and prop.function == function and prop.condition is not None:
            try:
                if not evaluate(prop.condition, actual):
                    out.append(prop.id)
            except (TypeError, KeyError) as exc:
                if strict:
                    from medvla_safety.errors import MedVLAError

                    raise MedVLAError(
                        f"property {prop.id!r} cannot be evaluated on the true state: {exc!r}"
                    ) from None
                out.append(prop.id)
    return tuple(out)
