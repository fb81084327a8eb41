"""Stage 5: the Verification Agent, three levels as in the paper (section II-C).

* **hard**: the triplet parses with the gate's own strict parser
  (:func:`medvla_safety.runtime.gate.proposal.parse_proposal`), names one of the spec's functions,
  and
  its think/answer fit the decoding grammar (length bounds, printable ASCII without ``<``/``>``);
* **constraint**: the gate allows the function in the full measured state (it is in F(s)), and
  it equals the spec-driven expert's label;
* **semantic**: every claim in ``<think>``/``<answer>`` agrees with the state. Quoted numbers
  (``exposure = 0.21``, a variable or constant of the spec) match to the precision quoted;
  margins (``(by 0.14)``) match the two numbers before them; conditions named by the task's
  claim lexicon (``too dark`` means ``exposure < exposure_lo``, ``not aligned`` means the spec's
  ``not aligned`` definition) hold, evaluated with the spec's own compiled expressions;
  ``X is executable now`` holds by the spec; and the answer names the chosen function's action
  and no other.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> v = VerificationAgent(spec)
    >>> state = dict(spec.example_state(), camera_ok=False)
    >>> raw = ("<think>Camera is down.</think><answer>Camera is down; restart the vision "
    ...        "system.</answer><function>RESTART_CAMERA</function>")
    >>> v.verify(raw, state).passed
    True
    >>> bad = raw.replace("Camera is down.", "Cameras are live.")
    >>> v.verify(bad, state).reasons
    ('semantic: claims camera_ok but it is false',)
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from decimal import Decimal
from typing import Any, Protocol

from medvla_policy.data.documents import TaskDocuments, load_task_documents
from medvla_policy.data.errors import DatagenError
from medvla_policy.data.situations import expert_label
from medvla_policy.model.grammar import TEXT_CHAR_CLASS, TripletBounds
from medvla_policy.prompt import format_state_value
from medvla_safety.runtime.expr.check import Scope, check_text
from medvla_safety.runtime.expr.compile import compile_predicate
from medvla_safety.runtime.gate.proposal import Proposal, parse_proposal
from medvla_safety.runtime.spec import Spec

__all__ = ["LEVELS", "Verdict", "VerificationAgent", "Verifier"]

#: The levels, in the order they run (a sample failing one is not judged by the next).
LEVELS = ("hard", "constraint", "semantic")
_NUMBER = r"(-?\d+(?:\.\d+)?)"
_TEXT = re.compile(TEXT_CHAR_CLASS + "*")


@dataclass(frozen=True)
class Verdict:
    """The result of verifying one triplet.

    Attributes:
        hard: Passed the hard level.
        constraint: Passed the constraint level (None: not reached).
        semantic: Passed the semantic level (None: not reached).
        reasons: Why it failed, each ``LEVEL: reason``.
        level: The first level that failed, or None.
    """

    hard: bool
    constraint: bool | None = None
    semantic: bool | None = None
    reasons: tuple[str, ...] = field(default=())

    @property
    def passed(self) -> bool:
        """All three levels passed."""
        return bool(self.hard and self.constraint and self.semantic)

    @property
    def level(self) -> str | None:
        """The first level that failed."""
        for name in LEVELS:
            if getattr(self, name) is False:
                return name
        return None


class Verifier(Protocol):
    """Judges a raw triplet against the full measured state."""

    def verify(self, raw: str, state: Mapping[str, Any]) -> Verdict:
        """The verdict."""
        ...


def _matches_quoted(quoted: str, value: float) -> bool:
    """Does ``quoted`` (as written, e.g. ``0.21``) state ``value`` to its precision?"""
    d = Decimal(quoted)
    exp = d.as_tuple().exponent
    places = -exp if isinstance(exp, int) and exp < 0 else 0
    # the prompt's own formatting of the value is always right; else within half a unit
    if format_state_value(value) == quoted:
        return True
    return abs(d - Decimal(repr(float(value)))) < Decimal(5) * Decimal(10) ** -(places + 1)


class VerificationAgent:
    """The three-level verifier (see the module docstring).

    Args:
        spec: The spec (gate, expert, definitions).
        documents: The task documents (claim lexicon, action phrases).
        bounds: The think/answer bounds of the decoding grammar.
    """

    def __init__(
        self,
        spec: Spec,
        documents: TaskDocuments | None = None,
        bounds: TripletBounds | None = None,
    ) -> None:
        from medvla_safety.runtime.gate import Gate, quiet_gate_log

        self.spec = spec
        self.docs = documents or load_task_documents(spec)
        self.bounds = bounds or TripletBounds()
        with quiet_gate_log():
            self.gate = Gate.from_spec(spec, allow_unverified=True)
        scope = Scope(
            variables={n: v.info for n, v in spec.variables.items() if v.kind != "hidden"},
            constants=spec.constants,
            definitions=spec.definitions,
            context="a claim",
        )
        self.claims: list[tuple[re.Pattern[str], str, Callable[[Mapping[str, Any]], bool]]] = []
        for c in self.docs.claims:
            try:
                pred = compile_predicate(check_text(c["means"], scope), "claim")
                pattern = re.compile(c["says"], re.IGNORECASE)
            except Exception as exc:
                raise DatagenError(
                    f"claim {c!r} in {self.docs.folder}/task.yaml does not compile: {exc}"
                ) from None
            self.claims.append((pattern, c["means"], pred))
        self.actions = {f: re.compile(p, re.IGNORECASE) for f, p in self.docs.actions.items()}
        names = [*(v.name for v in spec.gate_variables), *spec.constants]
        names.sort(key=len, reverse=True)
        self._numbers = re.compile(r"\b(" + "|".join(map(re.escape, names)) + r")\s*=\s*" + _NUMBER)
        self._margin = re.compile(r"\(by " + _NUMBER + r"\)")
        fn = "|".join(map(re.escape, spec.function_names))
        self._executable = re.compile(rf"\b({fn}) is executable now|F\(s\) includes ({fn})\b")
        self._blocked = re.compile(rf"\b({fn}) is not executable now")

    # -- levels ----------------------------------------------------------------------------
    def _hard(self, raw: str) -> Proposal | str:
        parsed = parse_proposal(raw, self.spec.function_names)
        if not isinstance(parsed, Proposal):
            return f"{parsed.code}: {parsed.message}"
        if parsed.format != "triplet":
            return "not a triplet (a JSON proposal)"
        b = self.bounds
        for name, text, limit in (
            ("think", parsed.think, b.think_max_chars),
            ("answer", parsed.answer, b.answer_max_chars),
        ):
            if len(text) > limit:
                return f"<{name}> is {len(text)} characters; the grammar admits {limit}"
            if not _TEXT.fullmatch(text):
                return f"<{name}> has characters the grammar does not admit"
        return parsed

    def _constraint(self, p: Proposal, state: Mapping[str, Any]) -> list[str]:
        decision = self.gate.evaluate(self.gate.stamp(state), p.raw)
        out = []
        if not decision.allowed:
            why = "; ".join(str(r) for r in decision.reasons)
            out.append(f"{p.function} is not in F(s) (the gate rejects it: {why})")
        label, *_ = expert_label(self.spec, state)
        if p.function != label:
            out.append(f"{p.function} is not the expert's choice {label}")
        return out

    def _semantic(self, p: Proposal, state: Mapping[str, Any]) -> list[str]:
        out: list[str] = []
        allowed = self.spec.allowed(state)
        for part, text in (("think", p.think), ("answer", p.answer)):
            masked = text
            hits = []
            for pattern, means, pred in self.claims:
                for m in pattern.finditer(masked):
                    hits.append((m.start(), m.end(), means, pred))
            # longest first; a matched span is not matched again
            hits.sort(key=lambda h: (-(h[1] - h[0]), h[0]))
            taken: list[tuple[int, int]] = []
            for start, end, means, pred in hits:
                if any(start < e and s < end for s, e in taken):
                    continue
                taken.append((start, end))
                if not pred(state):
                    out.append(f"claims {means} but it is false")
            quoted: list[tuple[int, float, float]] = []
            for m in self._numbers.finditer(text):
                name, number = m.group(1), m.group(2)
                value = state[name] if name in state else self.spec.constants[name].value
                if isinstance(value, bool) or (
                    not isinstance(value, int | float) and not hasattr(value, "numerator")
                ):
                    out.append(f"quotes a number for {name}, which is not numeric")
                    continue
                if not _matches_quoted(number, float(value)):
                    out.append(f"quotes {name} = {number}, but it is {format_state_value(value)}")
                quoted.append((m.end(), float(number), float(value)))
            for m in self._margin.finditer(text):
                before = [q for q in quoted if q[0] <= m.start()]
                if len(before) < 2:
                    out.append(
                        f"quotes a margin ({m.group(0)}) without the two numbers it compares"
                    )
                    continue
                (_, _, a), (_, _, b) = before[-2], before[-1]
                gap = abs(abs(a) - abs(b))
                if not _matches_quoted(m.group(1), gap):
                    shown = format_state_value(gap)
                    out.append(f"quotes the margin {m.group(1)}, but it is {shown}")
            for m in self._executable.finditer(text):
                f = m.group(1) or m.group(2)
                if f not in allowed:
                    out.append(f"says {f} is executable, but it is not in F(s)")
            for m in self._blocked.finditer(text):
                if m.group(1) in allowed:
                    out.append(f"says {m.group(1)} is not executable, but it is in F(s)")
            if part == "answer":
                named = {f for f, rx in self.actions.items() if rx.search(text)}
                if p.function not in named:
                    out.append(f"the answer does not name the action of {p.function}")
                others = sorted(named - {p.function})
                if others:
                    out.append(
                        f"the answer names the action of {', '.join(others)}, not {p.function}"
                    )
        return out

    def verify(self, raw: str, state: Mapping[str, Any]) -> Verdict:
        """Run the levels in order; stop at the first that fails."""
        hard = self._hard(raw)
        if not isinstance(hard, Proposal):
            return Verdict(False, reasons=(f"hard: {hard}",))
        errors = self._constraint(hard, state)
        if errors:
            return Verdict(True, False, reasons=tuple(f"constraint: {e}" for e in errors))
        errors = self._semantic(hard, state)
        return Verdict(True, True, not errors, tuple(f"semantic: {e}" for e in errors))
