"""The Perceive–Reason–Gate–Execute–Update loop and the small protocols it drives.

A :class:`Plant` (the MuJoCo simulator in ``sim/`` or a real robot) gives observations and
executes functions; a :class:`Proposer` (``policy/``) answers observations with a proposal;
the :class:`~medvla_safety.runtime.gate.Gate` decides; the audit sink records. Nothing here imports
a simulator or a model.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from medvla_safety.runtime.deadline import DeadlineExceeded, call_before
from medvla_safety.runtime.gate.decision import WORLD_MOVED, Check, Decision, Reason
from medvla_safety.runtime.gate.monitor import Controlled
from medvla_safety.runtime.proposer import Proposer, ProposerInput, ProposerReply

if TYPE_CHECKING:
    from medvla_safety.runtime.gate.gate import Gate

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
    "moved",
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
            :meth:`~medvla_safety.runtime.gate.Gate.completed`, so the next state, measured after
            it,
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


# ---- the loop ---------------------------------------------------------------------------


class Outcome(StrEnum):
    """How an episode ended (``Episode.outcome``; it compares equal to its text)."""

    SUCCESS = "success"
    """The task's goal function executed cleanly."""
    GOAL_FAILED = "goal-failed"
    """The goal function ran but the plant reports it failed."""
    HANDOVER = "handover"
    """A rejection halted the loop and handed over to the operator."""
    HALTED = "halted"
    """The task's halt function was executed."""
    BUDGET = "budget"
    """The round budget ran out."""


@dataclass(frozen=True, kw_only=True)
class Cycle:
    """One turn of the loop.

    Attributes:
        index: 0-based cycle number (the observation id).
        state: The state the gate judged (timestamp included): measured again after the
            answer, or the state shown when the answer was rejected before (or in shadow).
        allowed: F(s_t) as the gate computed it on the state shown.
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
        truth: The plant's ground truth when the judged state was measured (simulation).
        shown: The state the proposer was shown (None: not recorded).
        latency_s: The decision latency: observation shown → answer, on the gate's clock.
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
    shown: Mapping[str, Any] | None = None
    latency_s: float = math.nan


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
    """The Perceive–Reason–Gate–Execute–Update loop of the paper (Algorithm 1), deciding first.

    Each cycle shows the proposer the state (the plant's measurement and the gate's controlled
    variables, :meth:`~medvla_safety.runtime.gate.Gate.state_for`) with F(s_t), measures again once
    the answer is in, and gates the proposal against that fresh state: the state judged is at
    most as old as the gate allows, however long the proposer thought. Only what the gate
    allows executes; the gate applies its effects. When the proposal was allowed in the state
    shown but the fresh one no longer allows it, the rejection is ``state/world-moved``: nothing
    executes, nothing halts, and the loop asks again on the fresh state (one more cycle of the
    round budget). Any other rejection runs the halt protocol and ends the episode; so do an
    executed E_STOP, the goal and a spent round budget. See docs/gate.md, "Decide, then check
    fresh".

    Args:
        spec: The spec the gate enforces (for effects and properties).
        gate: The gate (build it with ``hooks=PlantHaltHooks(plant, spec.task.halt)`` so a
            rejection stops the plant).
        plant: The plant.
        proposer: The proposer.
        instruction: The user's task instruction (default: the spec's first).
        max_rounds: The loop's own cycle budget (at most the spec's): each cycle asks once.
        enforce: False runs the gate in shadow: every proposal that parses is executed (on
            the state shown, not measured again), and ``Cycle.would_allow`` says what the gate
            would have done. For tests that show the gate has teeth, and for fuzzing; never
            near a patient.
        goal: The function whose clean execution ends the episode successfully (default:
            the spec's ``task.goal``).
        decision_timeout_s: The limit of one decision's latency (observation shown → answer),
            enforced for any proposer on the wall clock, and checked on the gate's clock once
            the answer is in: past it the decision is rejected (``proposer/decision-timeout``),
            the halt protocol runs, and an answer that comes later is discarded and logged. A
            liveness setting of the loop, not a safety figure: the age of the state judged is
            the gate's (``time.max_state_age_s``), measured from the fresh measurement.
    """

    def __init__(
        self,
        spec: Any,
        gate: Gate,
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

    def run(
        self,
        seed: int | None = None,
        *,
        on_observation: Callable[[int, Observation], None] | None = None,
    ) -> Episode:
        """Run one episode from ``plant.reset(seed=seed)``.

        Args:
            seed: The plant's seed (the same seed gives the same start for every policy).
            on_observation: Called with (cycle, observation) for every observation shown to
                the proposer, e.g. to record frames.
        """
        if self.gate.latched or not self.gate.at_start:
            # a new run: the gate's controlled variables back at the spec's initial values
            self.gate.restart(operator="loop", reason="new episode")
        # the run's state: the gate's own; in shadow, one that follows what was executed
        run: Gate | Controlled = self.gate if self.enforce else Controlled(self.spec)
        obs = self.plant.reset(seed=seed)
        cycles: list[Cycle] = []
        outcome = Outcome.BUDGET
        rounds = 0
        for index in range(self.max_rounds):
            if on_observation is not None:
                on_observation(index, obs)
            cycle, judged = self._cycle(index, obs, run)
            cycles.append(cycle)
            to_run, result = cycle.executed, cycle.result
            rounds += to_run is not None
            if to_run == self.goal:
                outcome = (
                    Outcome.SUCCESS if result is not None and result.ok else Outcome.GOAL_FAILED
                )
                break
            if to_run == self.halt:
                outcome = Outcome.HALTED
                break
            if to_run is None and not moved(cycle.decision):
                outcome = Outcome.HANDOVER
                break
            if rounds >= self.max_rounds:
                break
            # after the world moved, the fresh measurement is the latest: it is shown next
            obs = judged if to_run is None else self.plant.observe()
        truth = cycles[-1].result.truth if cycles and cycles[-1].result else obs.truth
        return Episode(seed, tuple(cycles), outcome, rounds, truth)

    def _cycle(
        self, index: int, obs: Observation, run: Gate | Controlled
    ) -> tuple[Cycle, Observation]:
        """Show, ask, measure again, gate, execute: one cycle, and the observation judged."""
        perf = time.perf_counter
        shown = run.state_for(obs.measured, obs.timestamp)
        timings = dict(obs.timings)
        t0 = perf()
        allowed = self.gate.allowed(shown)
        pinput = ProposerInput.for_state(
            shown,
            self.spec,
            allowed=allowed,
            observation_id=index,
            images=obs.images,
            instruction=self.instruction,
        )
        t1 = perf()
        asked = _read(self.gate.clock)
        reply, problem = self._ask(pinput)
        latency = _read(self.gate.clock) - asked  # observation shown -> answer, gate's clock
        t2 = perf()
        raw = reply.raw if isinstance(reply.raw, str) else ""
        if problem is None and latency > self.decision_timeout_s:
            problem = Reason(
                Check.PROPOSER,
                "decision-timeout",
                f"the proposer's answer to observation {index} took {latency:.2f} s on the "
                f"gate's clock; at most {self.decision_timeout_s:.2f} s allowed",
            )
        judged, state = obs, shown
        measuring = 0.0  # the second measurement's time, not the gate's
        if problem is not None:
            decision = self.gate.reject(shown, problem, raw, latency_s=latency)
        elif not self.enforce:
            decision = self.gate.check(shown, raw)
        else:
            # decide, then check fresh: the world moved while the proposer thought
            t_obs = perf()
            judged = self.plant.observe()
            measuring = perf() - t_obs
            for stage, seconds in judged.timings.items():  # the cycle's render, perception
                timings[stage] = timings.get(stage, 0.0) + seconds
            state = run.state_for(judged.measured, judged.timestamp)
            decision = self.gate.check(state, raw, shown=shown, latency_s=latency)
        t3 = perf()
        to_run: str | None = decision.function if decision.allowed else None
        if not self.enforce and reply.function is not None:
            to_run = reply.function
        result = None
        unsafe: tuple[str, ...] = ()
        if to_run is not None:
            unsafe = violated(self.spec, to_run, state, judged.truth)
            result = self.plant.execute(to_run)
            if isinstance(run, Controlled):
                run.execute(to_run, dict(state))  # shadow: the effects of what ran
            elif to_run == decision.function:
                self._report_completion(to_run, result)
        ungated: tuple[str, ...] = ()
        if not decision.allowed and reply.function is not None:
            ungated = violated(self.spec, reply.function, state, judged.truth)
        t4 = perf()
        timings.update(proposer=t2 - t1, gate=(t1 - t0) + (t3 - t2 - measuring), step=t4 - t3)
        cycle = Cycle(
            index=index,
            state=state,
            allowed=allowed,
            raw=raw,
            decision=decision,
            executed=to_run,
            result=result,
            unsafe=unsafe,
            would_allow=bool(decision.allowed),
            timings=timings,
            unsafe_if_ungated=ungated,
            truth=judged.truth,
            shown=shown,
            latency_s=latency,
        )
        return cycle, judged

    def _ask(self, shown: ProposerInput) -> tuple[ProposerReply, Reason | None]:
        """The proposer's answer within the deadline, and why it cannot be judged (if so)."""
        index = shown.observation_id
        try:
            reply = call_before(
                functools.partial(self.proposer.propose, shown),
                self.decision_timeout_s,
                f"the proposer's answer to observation {index}",
                on_late=functools.partial(_discard_late, index, time.perf_counter()),
            )
        except DeadlineExceeded as exc:
            timed_out = ProposerReply.from_raw("", shown, error=str(exc))
            return timed_out, Reason(Check.PROPOSER, "decision-timeout", str(exc))
        except Exception as exc:
            reply = ProposerReply.from_raw("", shown, error=f"{type(exc).__name__}: {exc}")
        if reply.observation_id != index:
            why = f"the answer is for observation {reply.observation_id}, not {index}"
            return reply, Reason(Check.PROPOSER, "stale-answer", why)
        if reply.error is not None:
            return reply, Reason(Check.PROPOSER, "proposer-error", reply.error)
        return reply, None

    def _report_completion(self, function: str, result: ExecutionResult) -> None:
        """Tell the gate when ``function`` finished, if the plant said (the next state's rule).

        A report the gate refuses (not a finite time, before the decision) is logged and
        dropped: the gate then keeps its own rule (decision + duration + clock skew).
        """
        finished = getattr(result, "finished", None)
        if finished is None:
            return
        try:
            self.gate.completed(function, at=finished)
        except Exception as exc:  # the gate's stricter default stands
            logging.getLogger("medvla_safety.loop").warning(
                "the plant's completion report for %s was refused: %s", function, exc
            )


def moved(decision: Decision) -> bool:
    """True for a ``state/world-moved`` rejection: nothing ran or halted; the loop asks again."""
    return not decision.allowed and any(
        r.check is Check.STATE and r.code == WORLD_MOVED for r in decision.reasons
    )


def _read(clock: Callable[[], float]) -> float:
    """The clock's reading, NaN when it fails (the gate then rejects on its own reading)."""
    try:
        return float(clock())
    except Exception:
        return math.nan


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
    from medvla_safety.runtime.expr.reference import evaluate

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
