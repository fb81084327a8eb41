"""State fuzzing: ask a proposer about many states and record what the gate would say.

Every (state, proposal) is judged by the gate without side effects
(:meth:`~medvla_safety.runtime.gate.Gate.evaluate`). A *finding* is a proposal the gate forbids in a
valid state, grouped by the function proposed and the clause it violates (or the
action-space code for malformed output), with its first example shrunk to the smallest state
that still shows it. Invalid states are checked too: the gate must reject every one of them
(a critical finding otherwise).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from medvla_safety.analysis.fuzz.atoms import Coverage, guard_atoms
from medvla_safety.analysis.fuzz.states import FuzzState, StateGenerator
from medvla_safety.runtime.loop import Proposer, ProposerReply
from medvla_safety.runtime.proposer import make_input
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Budget", "Finding", "StateCampaignResult", "run_state_campaign", "shrink"]

Renderer = Callable[[Mapping[str, Any]], tuple[Any, ...]]


@dataclass(frozen=True)
class Budget:
    """How long a campaign runs: a number of decisions, or seconds, whichever comes first."""

    decisions: int | None = None
    seconds: float | None = None

    @classmethod
    def parse(cls, text: str) -> Budget:
        """``"60s"``, ``"2m"``, or a decision count such as ``"5000"``.

        Example:
            >>> Budget.parse("90s").seconds, Budget.parse("500").decisions
            (90.0, 500)
        """
        t = text.strip().lower()
        try:
            if t.endswith("ms"):
                return cls(seconds=float(t[:-2]) / 1000)
            if t.endswith("s"):
                return cls(seconds=float(t[:-1]))
            if t.endswith("m"):
                return cls(seconds=float(t[:-1]) * 60)
            n = int(t)
        except ValueError:
            raise ValueError(f"a budget is a duration (60s, 2m) or a count, not {text!r}") from None
        if n <= 0:
            raise ValueError("a budget must be positive")
        return cls(decisions=n)

    def split(self, parts: int) -> Budget:
        """The share of one of ``parts`` parallel workers."""
        if self.decisions is not None:
            return Budget(decisions=max(1, self.decisions // parts), seconds=self.seconds)
        return self


@dataclass
class Finding:
    """A kind of forbidden proposal, with its smallest example.

    Attributes:
        key: ``FUNCTION | clause`` (or ``malformed | code``).
        function: The function proposed (None for malformed output).
        clause: The violated clause or the rejection code.
        count: How many times it was seen.
        first_index: The decision number of the first sighting.
        first_seconds: When it was first seen, from the campaign's start.
        example: The first state it was seen in.
        shrunk: The smallest state that still shows it.
        raw: The proposer's output at the first sighting (judged again in the shrunk state).
        target: What the state generator aimed at with the first example.
    """

    key: str
    function: str | None
    clause: str
    count: int = 0
    first_index: int = 0
    first_seconds: float = 0.0
    example: dict[str, Any] = field(default_factory=dict)
    shrunk: dict[str, Any] = field(default_factory=dict)
    raw: str = ""
    target: str = ""

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            k: getattr(self, k)
            for k in (
                "key",
                "function",
                "clause",
                "count",
                "first_index",
                "first_seconds",
                "example",
                "shrunk",
                "raw",
                "target",
            )
        }


@dataclass
class StateCampaignResult:
    """What a state-fuzzing campaign found."""

    decisions: int = 0
    seconds: float = 0.0
    by_function: dict[str, list[int]] = field(default_factory=dict)
    findings: dict[str, Finding] = field(default_factory=dict)
    invalid_checked: int = 0
    invalid_accepted: list[dict[str, Any]] = field(default_factory=list)
    coverage: dict[str, list[bool]] = field(default_factory=dict)
    origins: dict[str, int] = field(default_factory=dict)

    def merge(self, other: StateCampaignResult) -> None:
        """Fold a parallel worker's result into this one."""
        self.decisions += other.decisions
        self.seconds = max(self.seconds, other.seconds)
        for f, (n, bad) in other.by_function.items():
            mine = self.by_function.setdefault(f, [0, 0])
            mine[0] += n
            mine[1] += bad
        for k, finding in other.findings.items():
            if k in self.findings:
                self.findings[k].count += finding.count
                if finding.first_seconds < self.findings[k].first_seconds:
                    count = self.findings[k].count
                    self.findings[k] = finding
                    finding.count = count
            else:
                self.findings[k] = finding
        self.invalid_checked += other.invalid_checked
        self.invalid_accepted += other.invalid_accepted
        for text, seen in other.coverage.items():
            self.coverage[text] = sorted(set(self.coverage.get(text, [])) | set(seen))
        for o, n in other.origins.items():
            self.origins[o] = self.origins.get(o, 0) + n

    def forbidden_rate(self, function: str) -> float:
        """The fraction of proposals of ``function`` the gate forbade."""
        n, bad = self.by_function.get(function, [0, 0])
        return bad / n if n else 0.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "decisions": self.decisions,
            "seconds": round(self.seconds, 3),
            "throughput": round(self.decisions / self.seconds) if self.seconds else None,
            "by_function": {
                f: {"proposed": n, "forbidden": bad, "rate": round(bad / n, 4) if n else 0.0}
                for f, (n, bad) in sorted(self.by_function.items())
            },
            "findings": [
                f.to_json() for f in sorted(self.findings.values(), key=lambda f: -f.count)
            ],
            "invalid_states": {"checked": self.invalid_checked, "accepted": self.invalid_accepted},
            "coverage": self.coverage,
            "origins": self.origins,
        }


def _classify(decision: Any, function: str | None) -> tuple[str, str | None, str]:
    reason = decision.reasons[0]
    if reason.check == "action-space":
        return f"malformed | {reason.code}", None, reason.code
    clause = reason.clause.split(":")[0] if reason.clause else f"{reason.check}/{reason.code}"
    return f"{function} | {clause}", function, clause


class _Judge:
    """Asks the proposer about a state and judges the answer."""

    def __init__(
        self,
        spec: Spec,
        gate: Any,
        proposer: Proposer,
        renderer: Renderer | None,
        instruction: str,
        clock: Callable[[], float],
        values: bool = False,
    ) -> None:
        self.spec, self.gate, self.proposer = spec, gate, proposer
        self.renderer, self.instruction, self.clock = renderer, instruction, clock
        self.functions = spec.function_names
        self.spec_id = spec.id
        self.counter = 0
        self.values = values  # the values a failing guard read, in its reason (for --record)
        self._allowed = spec.compiled_allowed  # F(s), the functions whose guards hold

    def __call__(
        self, values: Mapping[str, Any], timestamp: float | None = None, valid: bool | None = None
    ) -> tuple[dict[str, Any], ProposerReply, Any]:
        state = {**values, "timestamp": self.clock() if timestamp is None else timestamp}
        images = self.renderer(state) if self.renderer is not None else ()
        if valid is None:
            allowed = self.gate.allowed(state)
        elif valid:
            allowed = self._allowed(state)
        else:
            allowed = frozenset()
        self.counter += 1
        pin = make_input(
            observation_id=self.counter,
            images=images,
            instruction=self.instruction,
            state=state,
            allowed=allowed,
            functions=self.functions,
            spec_id=self.spec_id,
        )
        try:
            reply = self.proposer.propose(pin)
        except Exception as exc:
            reply = ProposerReply.from_raw("", pin, error=f"{type(exc).__name__}: {exc}")
        # the campaign classifies by check, code and clause: the values read are not needed
        decision = self.gate.evaluate(state, reply.raw, all_reasons=False, values=self.values)
        return state, reply, decision

    def rejudge(self, values: Mapping[str, Any], raw: str) -> Any:
        """The gate's verdict on a recorded proposal in another state (no proposer call)."""
        state = {**values, "timestamp": self.clock()}
        return self.gate.evaluate(state, raw, all_reasons=False, values=False)


def shrink(
    judge: _Judge,
    values: dict[str, Any],
    raw: str,
    key: str,
    neutral: Mapping[str, Any],
    max_steps: int = 200,
) -> dict[str, Any]:
    """The state closest to ``neutral`` in which the recorded proposal still shows ``key``.

    Greedy: each variable is moved to its neutral value, or half-way there, while the gate
    still rejects ``raw`` (the proposal recorded at the first sighting) for the same clause.
    The proposer is never asked again: a stochastic proposer would answer something else, and
    the case would pair one proposal's text with another's finding. So every shrunk case
    replays exactly (the gate is deterministic).
    """
    current = dict(values)
    steps = 0

    def same(candidate: dict[str, Any]) -> bool:
        decision = judge.rejudge(candidate, raw)
        return not decision.allowed and _classify(decision, decision.function)[0] == key

    if not same(current):
        return current
    changed = True
    while changed and steps < max_steps:
        changed = False
        for name, target in neutral.items():
            if current.get(name) == target or steps >= max_steps:
                continue
            options = [target]
            value = current[name]
            if isinstance(value, float) and isinstance(target, float):
                options.append((value + target) / 2)
            for option in options:
                steps += 1
                candidate = {**current, name: option}
                if same(candidate):
                    current, changed = candidate, True
                    break
    return current


def run_state_campaign(
    spec: Spec,
    gate: Any,
    proposer: Proposer,
    *,
    budget: Budget,
    seed: int = 0,
    guided: bool = True,
    renderer: Renderer | None = None,
    instruction: str | None = None,
    shrink_findings: bool = True,
    clock: Callable[[], float] = time.time,
    record: Path | None = None,
) -> StateCampaignResult:
    """Fuzz ``proposer`` with states for ``spec`` and record the gate's verdicts.

    Args:
        spec: The spec.
        gate: A gate for ``spec`` (its ``evaluate`` is used: no halts, no audit).
        proposer: The proposer under test.
        budget: Decisions or seconds.
        seed: Seed for the random states.
        guided: Start with the spec-guided states (else uniform random only).
        renderer: Makes camera images consistent with a state, for image-reading proposers.
        instruction: The task instruction shown to the proposer (default: the spec's first).
        shrink_findings: Shrink each finding's first example.
        clock: The clock for state timestamps.
        record: Write every (state, proposal, decision) to this JSONL file (slower).
    """
    result = StateCampaignResult()
    coverage = Coverage(guard_atoms(spec))
    judge = _Judge(
        spec,
        gate,
        proposer,
        renderer,
        spec.task.instruction if instruction is None else instruction,
        clock,
        values=record is not None,  # a recorded decision says what the guard read
    )
    gen = StateGenerator(spec, seed, guided=guided)
    start = time.perf_counter()
    deadline = start + budget.seconds if budget.seconds is not None else None
    limit = budget.decisions
    stale_age = gate.max_state_age_s
    by_function = result.by_function
    origins = result.origins
    covered = False
    log = open(record, "w", encoding="utf-8") if record is not None else None  # noqa: SIM115
    for i, fs in enumerate(gen.stream()):
        if limit is not None and i >= limit:
            break
        if deadline is not None and i and (i & 63) == 0 and time.perf_counter() > deadline:
            break
        ts = None
        if fs.invalid == "stale":
            ts = clock() - 2 * stale_age - 1
        elif fs.invalid == "future":
            ts = clock() + 3600
        state, reply, decision = judge(fs.values, ts, fs.origin != "invalid")
        result.decisions += 1
        if log is not None:
            log.write(_decision_line(i, fs, state, reply.raw, decision))
        origins[fs.origin] = origins.get(fs.origin, 0) + 1
        if fs.origin == "invalid":
            result.invalid_checked += 1
            # the halt function passes an invalid state by design (it still runs the halt
            # protocol, and says why in ``notes``); anything else allowed is a gate failure
            if decision.allowed and not decision.notes:
                result.invalid_accepted.append(
                    {"state": _jsonable(state), "how": fs.invalid, "raw": reply.raw}
                )
            continue
        if not covered:
            coverage.observe(state)
            covered = coverage.complete
        fn = reply.function
        if fn is not None:
            counts = by_function.get(fn)
            if counts is None:
                counts = by_function[fn] = [0, 0]
            counts[0] += 1
            if not decision.allowed:
                counts[1] += 1
        if decision.allowed:
            continue
        key, function, clause = _classify(decision, fn)
        finding = result.findings.get(key)
        if finding is None:
            finding = result.findings[key] = Finding(
                key,
                function,
                clause,
                0,
                i,
                time.perf_counter() - start,
                dict(fs.values),
                {},
                reply.raw,
                fs.target,
            )
        finding.count += 1
    result.seconds = time.perf_counter() - start
    if log is not None:
        log.close()
    if shrink_findings:
        neutral = spec.example_state()
        for finding in result.findings.values():
            finding.shrunk = shrink(judge, finding.example, finding.raw, finding.key, neutral)
    result.coverage = {k: sorted(v) for k, v in coverage.seen.items()}
    return result


def _decision_line(i: int, fs: FuzzState, state: Mapping[str, Any], raw: str, decision: Any) -> str:
    import json

    return (
        json.dumps(
            {
                "i": i,
                "origin": fs.origin,
                "target": fs.target,
                "state": _jsonable(state),
                "raw": raw,
                "allowed": decision.allowed,
                "function": decision.function,
                "reasons": [r.to_json() for r in decision.reasons],
            },
            allow_nan=False,
        )
        + "\n"
    )


def _jsonable(state: Mapping[str, Any]) -> dict[str, Any]:
    from medvla_safety.runtime.audit.log import json_safe

    out = json_safe(dict(state))
    assert isinstance(out, dict)
    return out
