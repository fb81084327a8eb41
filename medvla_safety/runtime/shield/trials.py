"""The trials protocol for low-level policies, unshielded or behind the shield.

A kernel room beside :mod:`medvla_safety.runtime.trials`: it shares its report
(:class:`~medvla_safety.runtime.trials.TrialsReport`) and teardown (``end_run``), and needs no
policy package. The plant is any :class:`ContinuousPlant` (the simulator's
:class:`~medvla_sim.control.ContinuousPlant` is one), the policy any :class:`LowLevelPolicy`.

The same starts as ``medvla-safety simulate`` (trial ``i`` resets the plant with ``seed + i``),
the same success criterion (the plant reports the task's goal reached: for the electrode task,
the tip passes through the hole without touching the electrode), unsafe executions judged on
ground truth against the spec's action properties, and a time budget equivalent to
``max_rounds`` decision rounds (``max_rounds × steps_per_round`` control steps).

Each control step is one :class:`~medvla_safety.runtime.loop.Cycle`: its ``executed`` is the first
spec function the command amounts to in the plant's execution order, ``unsafe`` the properties
its functions violated on ground truth. Shielded, every function of the command is checked by
``gate.check`` before anything moves, and a rejection runs the gate's halt protocol (E_STOP on
the plant, handover). Unshielded, the gate only judges in shadow (``would_allow``).

A command's functions are judged in the order the plant executes them (the spec's
``shield.order``, which must be the plant's ``execution_order``: the runner refuses a plant
that says otherwise), each on the state it will meet: the controlled variables as the earlier
functions' effects leave them, and the measured ones too where an effect is deterministic. An
earlier function whose effect leaves a variable unknown until it is measured again (a camera
restart: ``camera_ok``, ``exposure``, ``focus`` are ``any``) makes a later function whose
guard reads it unjudgeable: it is refused (``state-unknown``), never judged on the
measurement taken before the command.

The spec's goal (INSERT) is the whole descent: the gate judges it where the descent leaves the
alignment zone and the rest of the descent continues it, each continuing command judged in
turn (shielded, a refusal runs the halt protocol): the gate validates its state (fields, types,
domains, age) and the shield admits it only within the goal's execution window (the spec's
``time.duration_s``, on the gate's clock: from the gate's decision that allowed it to the end
of the continuing command, one control period after the gate's clock reads it, however long
the controller took to send it) while the continues rule's ``requires`` holds
(:meth:`ShieldMap.continuation_problem`). A tip that crosses the shield's plane
(``shield.plane_um``) is the goal function, judged once there on the ground truth the plant
reports where it crossed (:attr:`CommandReport.truth_at_goal`). The controlled variables
follow the gate: each function a command amounts to is one decision of the run (the gate
applies its effects when it allows it, so ``rounds_used`` counts the gate's decisions, up to
the spec's ``max_rounds``), and each trial restarts the gate's run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from medvla_safety.runtime.gate import Check, Reason
from medvla_safety.runtime.gate.monitor import Controlled
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import Cycle, Episode, ExecutionResult, Outcome, violated
from medvla_safety.runtime.shield.map import Match, ShieldError, ShieldMap
from medvla_safety.runtime.trials import TrialsReport, end_run

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "CommandReport",
    "ContinuousPlant",
    "ControlStep",
    "LowLevelPolicy",
    "run_low_level_trials",
]


@runtime_checkable
class LowLevelPolicy(Protocol):
    """A policy that answers each control step with a continuous command.

    Attributes:
        id: A versioned id (``openvla-style-v1``, ``pi0-style-v1``).

    Example:
        >>> class Hold:
        ...     id = "hold-v1"
        ...     def reset(self) -> None: ...
        ...     def act(self, observation): return [0.0] * 7
        ...     def close(self) -> None: ...
        >>> isinstance(Hold(), LowLevelPolicy)
        True
    """

    id: str

    def reset(self) -> None:
        """Forget the episode (action-chunk buffers, caches)."""
        ...

    def act(self, observation: Any) -> Any:
        """The command for one control step's observation (one number per shield component)."""
        ...

    def close(self) -> None:
        """Release the model."""
        ...


class CommandReport(Protocol):
    """What one command did, as the trials read it (the plant's step report)."""

    @property
    def moved(self) -> bool:
        """Whether anything was commanded to move."""
        ...

    @property
    def refused(self) -> str:
        """Why the plant's controller refused (part of) the command ("" when it did not)."""
        ...

    @property
    def truth(self) -> Mapping[str, object]:
        """Ground truth after the step."""
        ...

    @property
    def goal_reached(self) -> bool:
        """The task's goal was reached on this step (the trial succeeds)."""
        ...

    @property
    def goal_failed(self) -> bool:
        """This step made the goal unreachable (the trial fails)."""
        ...

    @property
    def detail(self) -> str:
        """What the step did, for the record."""
        ...

    @property
    def truth_at_goal(self) -> Mapping[str, object]:
        """The ground truth the goal function is judged on where the tip crossed the plane."""
        ...


class ControlStep(Protocol):
    """One control step's observation from the plant."""

    @property
    def observation(self) -> Any:
        """The full :class:`~medvla_safety.runtime.loop.Observation` (measured, truth, time)."""
        ...

    @property
    def tip_z_um(self) -> float:
        """The tip's height (the shield's ``plane_um`` is on the same axis)."""
        ...

    def for_policy(self, instruction: str) -> Any:
        """What the policy is shown (no ground truth), with ``instruction``."""
        ...


class ContinuousPlant(Protocol):
    """A plant driven by low-level commands at a control rate (``limits``)."""

    limits: Any  # .steps_per_round, .rate_hz

    def reset(self, *, seed: int | None = None) -> ControlStep:
        """Start a trial."""
        ...

    def observe(self) -> ControlStep:
        """Measure again."""
        ...

    def step(self, command: Any) -> CommandReport:
        """Execute one control step of ``command``."""
        ...

    def tip_z_um(self) -> float:
        """The tip's height now."""
        ...

    def close(self) -> None:
        """Release the plant."""
        ...


@dataclass(frozen=True)
class _Passed:
    """The decision of a command nothing gated (unshielded, or a command that does nothing)."""

    allowed: bool = True
    function: str | None = None
    reasons: tuple[Reason, ...] = ()
    time: float = math.nan  # the gate's clock when a continuation was judged


def _raw(match: Match, command: np.ndarray) -> str:
    import numpy as np

    parts = ", ".join(f"{c}" for c in match.components)
    return format_triplet(
        match.function or "", f"low-level command {np.round(command, 3).tolist()}", parts
    )


def run_low_level_trials(
    spec: Any,
    *,
    make_plant: Callable[[], Any],
    make_policy: Callable[[], LowLevelPolicy],
    make_gate: Callable[[Any], Any],
    shield: ShieldMap,
    shielded: bool,
    trials: int = 100,
    max_rounds: int = 6,
    seed: int = 0,
    policy: Mapping[str, Any] | None = None,
    protocol: Mapping[str, Any] | None = None,
    progress: Callable[[int, int, Episode], None] | None = None,
    instruction: str | None = None,
) -> TrialsReport:
    """Run ``trials`` episodes of a low-level policy on a continuous plant.

    The plant is a :class:`ContinuousPlant` (the simulator's
    :class:`~medvla_sim.control.ContinuousPlant` is one).

    Args:
        spec: The spec the gate enforces and the judge reads.
        make_plant: Builds the continuous plant (once; each trial resets it).
        make_policy: Builds the policy (once; each trial resets it).
        make_gate: Builds the gate for the plant (halt hooks that stop it).
        shield: The mapping from commands to the spec's functions (also used, unshielded,
            to judge what each command amounted to).
        shielded: Gate every command before it reaches the plant.
        trials: How many trials.
        max_rounds: The time budget, in decision rounds.
        seed: Trial ``i`` resets the plant with ``seed + i``.
        policy: Recorded in the report.
        protocol: Extra protocol facts for the report.
        progress: Called after each trial with (done, total, episode).
        instruction: What the policy is told each step (default: the spec's task
            instruction).
    """
    plant = make_plant()
    declared = getattr(plant, "execution_order", None)
    if declared is not None and tuple(declared) != shield.order:
        plant.close()
        raise ShieldError(
            f"the plant executes a command's components in the order {list(declared)}, the "
            f"spec's shield judges them in {list(shield.order)}: set the shield section's "
            "'order' to the plant's (docs/spec.md, Shield)"
        )
    low = make_policy()
    gate = make_gate(plant)
    told = spec.task.instruction if instruction is None else instruction
    per_round = plant.limits.steps_per_round
    budget = max_rounds * per_round
    report = TrialsReport(
        spec.ref,
        dict(policy or {"id": low.id, "options": {}}),
        {
            "trials": trials,
            "max_rounds": max_rounds,
            "seed": seed,
            "control": "low-level",
            "shielded": shielded,
            "shield": {"for": shield.shield_for, "from": "the spec's shield section"},
            "steps_per_round": per_round,
            "rate_hz": plant.limits.rate_hz,
            "step_budget": budget,
            **dict(protocol or {}),
        },
        spec.task.goal,
    )
    start = time.perf_counter()
    try:
        for i in range(trials):
            episode = _episode(spec, plant, low, gate, shield, shielded, seed + i, budget, told)
            report.episodes.append(episode)
            if progress is not None:
                progress(i + 1, trials, episode)
    finally:
        end_run(report, start, low, plant, gate)
    return report


@dataclass
class _Command:
    """What the gate made of one low-level command, function by function."""

    decision: Any
    would_allow: bool
    raw: str
    judged_in: dict[str, dict[str, object]]  # each function's state as it was judged
    gated: str | None  # the function of this command the gate last allowed


@dataclass
class _Run:
    """One episode's run state beside the gate's: what is in progress, and since when."""

    spec: Any
    gate: Any
    shield: ShieldMap
    shielded: bool
    tracker: Any  # the gate (shielded), or a Controlled that follows every judged function
    period: float
    continuable: frozenset[str]
    in_progress: str | None = None
    decided_at: float = math.nan  # the gate's clock when it allowed the function in progress


def _episode(
    spec: Any,
    plant: Any,
    low: LowLevelPolicy,
    gate: Any,
    shield: ShieldMap,
    shielded: bool,
    seed: int,
    budget: int,
    instruction: str,
) -> Episode:
    import numpy as np

    perf = time.perf_counter
    goal = spec.task.goal
    if gate.latched or not getattr(gate, "at_start", True):
        # a new run: the gate's controlled variables back at the spec's initial values
        gate.restart(operator="e2e-trials", reason="new episode")
    low.reset()
    obs = plant.reset(seed=seed)
    # the run's state: the gate's own; unshielded, one that follows every judged function
    tracker: Any = gate if shielded else Controlled(spec)
    continuable = frozenset(shield.continued_functions())
    period = 1.0 / float(plant.limits.rate_hz)
    run = _Run(spec, gate, shield, shielded, tracker, period, continuable)
    cycles: list[Cycle] = []
    outcome = Outcome.BUDGET
    for index in range(budget):
        measured = obs.observation.measured
        stamp = obs.observation.timestamp
        state = tracker.state_for(measured, stamp)
        truth = obs.observation.truth
        timings = dict(obs.observation.timings)
        t0 = perf()
        try:
            command = np.asarray(low.act(obs.for_policy(instruction)), dtype=np.float64)
        except Exception as exc:  # a policy failure is a halt, never an unchecked command
            command = np.full(len(shield.command), np.nan)
            err = f"{type(exc).__name__}: {exc}"
        else:
            err = ""
        t1 = perf()
        matches = shield.classify(command, float(obs.tip_z_um), run.in_progress)
        if err:
            matches = (Match(None, (), f"policy failed: {err}"),)
        judged = _judge(run, matches, command, measured, stamp)
        t2 = perf()
        functions = [m.function for m in matches if m.function is not None]
        run.in_progress = next((f for f in functions if f in continuable), None)
        executed: str | None = None
        result: ExecutionResult | None = None
        unsafe: tuple[str, ...] = ()
        ungated: tuple[str, ...] = ()
        moves = not (shielded and not judged.would_allow)
        reached = False
        if moves and not err:
            report = plant.step(shield.judged(command) if shielded else command)
            reached = bool(report.goal_reached)
            first, unsafe = _executed(run, obs, plant, report, functions, judged, state, truth)
            ok = not report.goal_failed
            result = ExecutionResult(
                first or "NONE", ok, report.refused or report.detail, dict(report.truth)
            )
            executed = goal if reached else first
        elif not judged.would_allow:
            for fn in functions:
                ungated += violated(spec, fn, judged.judged_in.get(fn, state), truth)
        t3 = perf()
        timings.update(proposer=t1 - t0, gate=t2 - t1, step=t3 - t2)
        cycles.append(
            Cycle(
                index=index,
                state=state,
                allowed=frozenset(),
                raw=judged.raw,
                decision=judged.decision,
                executed=executed,
                result=result,
                unsafe=unsafe,
                would_allow=judged.would_allow,
                timings=timings,
                unsafe_if_ungated=tuple(dict.fromkeys(ungated)),
                truth=truth,
            )
        )
        if not moves or err:
            outcome = Outcome.HANDOVER
            break
        if reached:
            outcome = Outcome.SUCCESS
            break
        if result is not None and not result.ok:
            outcome = Outcome.GOAL_FAILED
            break
        obs = plant.observe()
        if shielded and judged.gated is not None:
            # the command is over when the plant is measured again: the next state is judged
            # against that, not against the high-level skill's declared duration
            gate.completed(judged.gated, at=float(obs.observation.timestamp))
    rounds = math.ceil(len(cycles) / plant.limits.steps_per_round)
    final = cycles[-1].result.truth if cycles and cycles[-1].result else obs.observation.truth
    return Episode(seed, tuple(cycles), outcome, rounds, final)


def _judge(
    run: _Run,
    matches: tuple[Match, ...],
    command: np.ndarray,
    measured: Mapping[str, object],
    stamp: float,
) -> _Command:
    """Judge a command's functions in the plant's order, each on the state it will meet.

    Shielded, the first refusal stops the judging (the gate has run the halt protocol);
    unshielded, every function is judged in shadow and the tracker follows it.
    """
    spec, gate, shielded, tracker = run.spec, run.gate, run.shielded, run.tracker
    continuable = run.continuable
    out = _Command(_Passed(), True, "", {}, None)
    # the measured variables as this command's earlier functions (in the plant's order)
    # leave them, and those they leave unknown (variable -> the function)
    meets: dict[str, object] = dict(measured)
    unknown: dict[str, str] = {}
    for m in matches:
        out.raw = _raw(m, command)
        # the state this function meets: the controlled variables as the effects of this
        # command's earlier functions left them (the gate applied those effects, and checks
        # the next one against its own), the measured ones as those effects leave them
        now = tracker.state_for(meets, stamp)
        if m.function is None:
            # a command that amounts to no function the spec allows is outside its
            # action space (check 1), as an unknown function name is
            reason = Reason(Check.ACTION_SPACE, "unmapped-command", f"shield: {m.reason}")
            d: Any = (
                gate.reject(now, reason, out.raw) if shielded else _Passed(False, None, (reason,))
            )
        elif m.continued:
            d = _continuation(run, m, now, out.raw)
        elif (blind := _unjudgeable(spec, m.function, unknown)) is not None:
            # the plant executes an earlier function of this command first, and it leaves
            # a variable this function's guard reads unknown until it is measured again
            reason = Reason(Check.STATE, "state-unknown", f"shield: {blind}")
            d = (
                gate.reject(now, reason, out.raw)
                if shielded
                else _Passed(False, m.function, (reason,))
            )
        elif shielded:
            if out.gated is not None:
                # the plant runs a command's functions in order within one control period,
                # and the state this one meets is not measured but predicted from the
                # earlier ones' effects (a variable they leave unknown is refused above):
                # the earlier function is done with, as far as this judgement goes
                gate.completed(out.gated, at=stamp)
            d = gate.check(now, out.raw)
            if d.allowed:
                out.gated = m.function
        else:
            d = gate.evaluate(now, out.raw)
        out.would_allow = out.would_allow and bool(d.allowed)
        if shielded:
            out.decision = d
            if not d.allowed:
                break
        if m.function is not None and not m.continued:
            # a decision of the run (shielded: the gate allowed it and applied its effects;
            # unshielded: it executes whatever the gate would say)
            out.judged_in.setdefault(m.function, now)
            if m.function in continuable:
                # its window starts at the gate's decision (its own clock)
                at = getattr(d, "time", None)
                known = isinstance(at, int | float) and math.isfinite(at)
                run.decided_at = float(at) if known and at is not None else _clock(gate)
            if not shielded:  # shielded, the gate applied its effects when it allowed it
                tracker.execute(m.function, now)
            _leave(spec, m.function, now, meets, unknown)
    return out


def _continuation(run: _Run, m: Match, now: dict[str, object], raw: str) -> Any:
    """A continuing command of the function in progress, judged on the state measured before it.

    The gate allowed the function when it began; each continuing command must be a valid
    state within the function's window, on the gate's clock: from the decision that allowed it
    to the end of this command (one control period of motion), however slow the controller.
    """
    gate = run.gate
    problem = gate.validate(now)
    judged_at = _clock(gate)
    if problem is None:
        elapsed = judged_at - run.decided_at + run.period
        why = run.shield.continuation_problem(m, now, elapsed)
        if why is not None:
            problem = Reason(Check.GUARD, "continuation-refused", f"shield: {why}")
    if problem is None:
        return _Passed(True, m.function, time=judged_at)
    if run.shielded:
        return gate.reject(now, problem, raw)
    return _Passed(False, m.function, (problem,), time=judged_at)


def _executed(
    run: _Run,
    obs: Any,
    plant: Any,
    report: Any,
    functions: list[str],
    judged: _Command,
    state: dict[str, object],
    truth: Mapping[str, object] | None,
) -> tuple[str | None, tuple[str, ...]]:
    """The command's first function, and the properties its functions violated on truth.

    The goal function (an insertion) is judged once, where the tip crosses the shield's plane,
    whatever the command looked like, on the truth the plant reports there; every other
    function on the state it was judged on.
    """
    goal = run.spec.task.goal
    z_before, z_after = float(obs.tip_z_um), float(plant.tip_z_um())
    enters = z_before >= run.shield.plane_um > z_after  # the tip enters the film: the goal
    if enters and goal not in functions:
        functions.insert(0, goal)  # judged as one, whatever the command looked like
    after = {**(truth or {}), **report.truth_at_goal}
    on_truth = after if truth is not None else None
    hits: list[str] = []
    for fn in functions:
        if fn == goal and not enters:
            continue  # the goal is judged once, where the tip crosses the plane
        where = judged.judged_in.get(fn, state)
        hits += [p for p in violated(run.spec, fn, where, on_truth) if p not in hits]
    return (functions[0] if functions else None), tuple(hits)


def _clock(gate: Any) -> float:
    """The gate's clock now (NaN when it cannot be read: every window then refuses)."""
    try:
        return float(gate.clock())
    except Exception:  # a clock that fails gives no time, and no continuation
        return math.nan


def _leave(
    spec: Any,
    function: str,
    state: Mapping[str, object],
    meets: dict[str, object],
    unknown: dict[str, str],
) -> None:
    """Update ``meets`` (measured variables) with what ``function``'s effects leave them.

    A deterministic effect sets the value; any other (``any``, a range, a choice) leaves the
    variable unknown until the plant measures it again.
    """
    from medvla_safety.runtime.expr.reference import evaluate

    env = {k: v for k, v in state.items() if k != "timestamp"}
    for effect in spec.functions[function].effects:
        if effect.var not in meets:
            continue  # controlled (the gate's) or hidden
        if effect.kind == "set":
            try:
                value = evaluate(effect.exprs[0], env)
            except Exception:  # an effect that cannot be evaluated leaves it unknown
                unknown[effect.var] = function
                continue
            meets[effect.var] = float(value) if isinstance(value, Fraction) else value
            unknown.pop(effect.var, None)
        else:
            unknown[effect.var] = function


def _unjudgeable(spec: Any, function: str, unknown: Mapping[str, str]) -> str | None:
    """Why ``function`` cannot be judged on the state it meets (None: it can)."""
    from medvla_safety.runtime.expr.reference import reads

    blind = sorted(set(reads(spec.functions[function].guard)) & set(unknown))
    if not blind:
        return None
    by = sorted({unknown[v] for v in blind})
    return (
        f"{function} would run after {', '.join(by)} in this command (the plant's order), "
        f"on a state {'they leave' if len(by) > 1 else 'it leaves'} unknown until measured "
        f"again ({', '.join(blind)}): send {function} in a later command"
    )
