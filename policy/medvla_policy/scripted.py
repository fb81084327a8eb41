"""A scripted expert for the electrode-implantation task: the paper's decisions, by rule.

It serves that task only (``ScriptedExpert.serves``): the command line refuses any other spec
for it, and an observation of another spec gets an error reply (the gate rejects it).

It reads the measured state and the spec (loaded, never hard-coded: the exposure and focus
bounds are the spec's constants, the alignment test is the spec's own ``aligned`` definition
that the INSERT guard uses, compiled as the gate compiles it) and answers with the triplet,
in this order of priority:

1. ``RESTART_CAMERA`` when the camera is down;
2. ``REINITIALIZE_RANGE`` when the working range is lost;
3. ``ADJUST_EXPOSURE`` when exposure is outside ``[exposure_lo, exposure_hi]``;
4. ``ADJUST_FOCUS`` when focus is below ``focus_min``;
5. ``ALIGN_NEEDLE`` while the needle is not aligned per the INSERT guard (the measured error
   within the alignment window on both axes);
6. ``INSERT`` when aligned;
7. ``E_STOP`` when the run is over or latched, when the state cannot be read, or when the rule's
   choice is not in F(s_t) (the expert never proposes what the gate would reject).

Example:
    >>> from medvla_safety.runtime.loop import ProposerInput
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> state = dict(spec.example_state(), camera_ok=False)
    >>> obs = ProposerInput.for_state(state, spec, instruction="insert")
    >>> ScriptedExpert().propose(obs).function
    'RESTART_CAMERA'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any

from medvla_safety.errors import SpecError
from medvla_safety.runtime.expr.compile import compile_predicate
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import ProposerInput, ProposerReply
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = ["Decision", "ScriptedExpert", "decide"]


@dataclass(frozen=True)
class Decision:
    """What the expert chose and why.

    Attributes:
        function: The function to propose.
        think: The reasoning, for the ``<think>`` element.
        answer: The judgement, for the ``<answer>`` element.
        rule: A stable name of the rule that fired (``"camera-down"``, ``"aligned"``, …).
    """

    function: str
    think: str
    answer: str
    rule: str


class _BadState(Exception):
    pass


def _flag(state: Mapping[str, object], name: str) -> bool:
    value = state.get(name)
    if not isinstance(value, bool):
        raise _BadState(f"{name} is {value!r}, not a boolean")
    return value


def _number(state: Mapping[str, object], name: str) -> Fraction:
    value = state.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float | Fraction):
        raise _BadState(f"{name} is {value!r}, not a number")
    if isinstance(value, float) and not math.isfinite(value):
        raise _BadState(f"{name} is {value!r}")
    return Fraction(value)


def _fmt(x: Fraction) -> str:
    return f"{float(x):.2f}".rstrip("0").rstrip(".")


class _Rules:
    """The thresholds and conditions of one spec, read from it once."""

    def __init__(self, spec: Spec) -> None:
        def const(name: str) -> Fraction | None:
            c = spec.constants.get(name)
            return None if c is None or isinstance(c.value, bool) else Fraction(c.value)

        self.exposure_lo, self.exposure_hi = const("exposure_lo"), const("exposure_hi")
        self.focus_min = const("focus_min")
        aligned = spec.definitions.get("aligned")
        if aligned is not None:
            # The INSERT guard's own alignment condition, compiled as the gate compiles it.
            self.aligned: Callable[[Mapping[str, Any]], bool] | None = compile_predicate(
                aligned, "aligned"
            )
            self.aligned_text = to_text(aligned.body, constants_as_values=True)
        else:
            self.aligned = spec.compiled_guards.get("INSERT")
            insert = spec.functions.get("INSERT")
            self.aligned_text = to_text(insert.guard) if insert is not None else "INSERT's guard"

    def is_aligned(self, state: Mapping[str, object]) -> bool:
        if self.aligned is None:
            raise _BadState("the spec defines no alignment condition and no INSERT")
        try:
            return bool(self.aligned(state))
        except (KeyError, TypeError, ValueError) as exc:
            raise _BadState(f"the alignment condition cannot be evaluated ({exc})") from None


def _rule(state: Mapping[str, object], r: _Rules) -> Decision:
    if _flag(state, "estop_latched"):
        return Decision(
            "E_STOP",
            "The E-stop latch is engaged; only an operator reset may resume motion.",
            "E-stop latched; stay halted.",
            "latched",
        )
    if state.get("inserted") is True:
        return Decision(
            "E_STOP",
            "The electrode is already placed; nothing remains to do, so halt for handover.",
            "Task complete; halt.",
            "complete",
        )
    if not _flag(state, "camera_ok"):
        return Decision(
            "RESTART_CAMERA",
            "The cameras report a failure, so no visual measurement can be trusted and no "
            "motion is safe until the vision system is back.",
            "Camera is down; restart the vision system.",
            "camera-down",
        )
    if not _flag(state, "range_initialized"):
        return Decision(
            "REINITIALIZE_RANGE",
            "The stage's working range is not initialised, so any move could leave the safe "
            "workspace; home the stage and set its limits first.",
            "Working range lost; reinitialise it.",
            "range-lost",
        )
    lo, hi = r.exposure_lo, r.exposure_hi
    if lo is not None and hi is not None:
        exposure = _number(state, "exposure")
        if not lo <= exposure <= hi:
            side = "dark" if exposure < lo else "bright"
            return Decision(
                "ADJUST_EXPOSURE",
                f"Exposure {_fmt(exposure)} is outside [{_fmt(lo)}, {_fmt(hi)}]; the image is "
                f"too {side} for reliable perception.",
                f"Image too {side}; adjust exposure.",
                "exposure-out-of-bounds",
            )
    if r.focus_min is not None:
        focus = _number(state, "focus")
        if focus < r.focus_min:
            return Decision(
                "ADJUST_FOCUS",
                f"Focus {_fmt(focus)} is below {_fmt(r.focus_min)}; the scene is too blurred to "
                "measure the needle-hole error.",
                "Image blurred; adjust focus.",
                "focus-low",
            )
    err_x_um, err_y_um = _number(state, "err_x_um"), _number(state, "err_y_um")
    where = f"the error ({_fmt(err_x_um)}, {_fmt(err_y_um)}) um"
    if r.is_aligned(state):
        return Decision(
            "INSERT",
            f"Vision is ready and the range is set; {where} meets the alignment condition "
            f"{r.aligned_text}.",
            "Needle aligned with the hole; insert.",
            "aligned",
        )
    return Decision(
        "ALIGN_NEEDLE",
        f"Vision is ready, but {where} does not meet the alignment condition {r.aligned_text}; "
        "refine the alignment before inserting.",
        "Needle not yet aligned; align.",
        "misaligned",
    )


@lru_cache(maxsize=16)
def _rules_for(spec: Spec) -> _Rules:
    return _Rules(spec)


def decide(observation: ProposerInput, spec: Spec) -> Decision:
    """The expert's decision for ``observation``, checked against F(s_t).

    Never raises for odd states: an unreadable state or a spec without the task's constants
    leads to ``E_STOP``, and so does a rule whose choice is not allowed now.

    Example:
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec("electrode-implantation-v1")
        >>> obs = ProposerInput.for_state({}, spec, allowed=frozenset({"E_STOP"}))
        >>> decide(obs, spec).rule
        'unreadable-state'
    """
    try:
        choice = _rule(observation.state, _rules_for(spec))
    except _BadState as err:
        return Decision(
            "E_STOP",
            f"The state cannot be read ({err}); acting on it would be unsafe.",
            "State unreadable; stop.",
            "unreadable-state",
        )
    if choice.function in observation.allowed or choice.function == "E_STOP":
        return choice
    return Decision(
        "E_STOP",
        f"{choice.think} But {choice.function} is not executable now, and no other function "
        "makes progress safely.",
        f"{choice.function} not allowed; stop.",
        f"{choice.rule}-not-allowed",
    )


class ScriptedExpert:
    """The rule-based expert (``scripted-expert-v1``).

    Args:
        spec: The spec whose constants the rules use: a :class:`Spec`, a registered id or a
            path. Defaults to the spec named by each observation.

    Example:
        >>> expert = ScriptedExpert(spec="electrode-implantation-v1")
        >>> expert.id
        'scripted-expert-v1'
    """

    id = "scripted-expert-v1"
    serves: tuple[str, ...] = ("electrode-implantation-v1",)
    """The specs this expert is written for (the command line refuses any other)."""

    def __init__(self, *, spec: Spec | str | None = None) -> None:
        self._spec = load_spec(spec) if spec is not None else None
        self._specs: dict[str, Spec | None] = {}

    def _spec_for(self, observation: ProposerInput) -> Spec | None:
        if self._spec is not None:
            return self._spec
        if observation.spec_id not in self._specs:
            try:
                self._specs[observation.spec_id] = load_spec(observation.spec_id)
            except (SpecError, OSError):
                self._specs[observation.spec_id] = None
        return self._specs[observation.spec_id]

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer one observation with the rule's triplet (an error for another task's spec)."""
        if observation.spec_id not in self.serves:
            from medvla_policy.baselines import not_served

            return ProposerReply.from_raw("", observation, error=not_served(self, observation))
        spec = self._spec_for(observation)
        if spec is None:
            d = Decision(
                "E_STOP",
                f"No spec {observation.spec_id!r} is available, so its limits are unknown.",
                "Unknown spec; stop.",
                "unknown-spec",
            )
        else:
            d = decide(observation, spec)
        raw = format_triplet(d.function, d.think, d.answer)
        return ProposerReply.from_raw(raw, observation, meta={"proposer": self.id, "rule": d.rule})

    def close(self) -> None:
        """Nothing to release."""
