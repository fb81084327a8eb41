"""Stage 4: the Robot Agent, who writes the target triplet for each retained sample.

:class:`OfflineRobotAgent` (default): the function is the spec-driven expert's label
(:func:`medvla_policy.scripted.decide`, F(s) from the spec); the reasoning states the facts that
decide it in varied wording: what the views show, which bound is violated and by how much,
and why the chosen function is executable now. Every fact is phrased so the Verification
Agent's claim lexicon can check it. With ``--observation vision`` the image-derived numbers
are not quoted (the model reads them from the images); the judgement is qualitative. With
``vision_readout`` (``datagen --vision-readout``) the vision-mode reasoning instead opens with
a **readout** of the views in a fixed order and wording, as far as the expert's chain of checks
goes: the brightness, the sharpness, the needle's offsets from the hole rounded to whole
micrometres (``err_x_um = -12, err_y_um = 3``: what the model must read off the views, quoted
so the Verification Agent checks them), whether the needle is aligned; then the decision. The
decision is then tied to what the reasoning says the views show. Full mode is unchanged.

:class:`LLMRobotAgent` asks a model behind an OpenAI-compatible server, through the project's
own proposer (:class:`medvla_policy.openai_compat.OpenAICompatibleProposer`).

Both fit the think/answer bounds of the decoding grammar
(:class:`medvla_policy.model.grammar.TripletBounds`).
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Protocol

from medvla_policy.data.errors import DatagenError
from medvla_policy.data.llm import AgentServer
from medvla_policy.model.grammar import TripletBounds
from medvla_policy.prompt import Prompt, format_state_value
from medvla_policy.scripted import Decision, decide
from medvla_safety.runtime.gate.proposal import Proposal, format_triplet
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec

__all__ = ["LLMRobotAgent", "OfflineRobotAgent", "RobotAgent", "RobotInput"]


@dataclass(frozen=True)
class RobotInput:
    """What the Robot Agent answers.

    Attributes:
        observation: Full measured state, F(s) by the spec, the instruction and the images.
        prompt: The prompt the trained model will see.
        observation_mode: ``full`` or ``vision``.
        image_variables: The variables read from the images.
    """

    observation: ProposerInput
    prompt: Prompt
    observation_mode: str
    image_variables: frozenset[str]


class RobotAgent(Protocol):
    """Writes the ``<think>…</think><answer>…</answer><function>…</function>`` target."""

    def respond(self, item: RobotInput, rng: random.Random) -> str:
        """The raw triplet."""
        ...

    def close(self) -> None:
        """Release resources."""
        ...


def _n(x: object) -> str:
    return format_state_value(x)


def _by(a: object, b: object) -> str:
    """``by X``: how far ``|a|`` is from ``|b|``, from the numbers as quoted."""
    return "by " + _n(abs(abs(Fraction(_n(a))) - abs(Fraction(_n(b)))))


class OfflineRobotAgent:
    """The expert's label with reasoning in varied wording (see the module docstring).

    Args:
        spec: The spec (its constants and definitions name the bounds).
        bounds: Length bounds of think and answer.
        vision_readout: In vision mode, open the reasoning with the readout of the views (see
            the module docstring).
    """

    def __init__(
        self, spec: Spec, bounds: TripletBounds | None = None, *, vision_readout: bool = False
    ) -> None:
        self.spec = spec
        self.bounds = bounds or TripletBounds()
        self.vision_readout = vision_readout
        self.k: dict[str, Any] = {n: c.value for n, c in spec.constants.items()}

    # -- facts ------------------------------------------------------------------------------
    def _camera(self, s: Mapping[str, Any], rng: random.Random) -> str:
        if s["camera_ok"]:
            return rng.choice(("cameras are live", "both cameras are healthy", "camera is working"))
        return rng.choice(("camera is down", "views are black", "there is no live frame"))

    def _range(self, s: Mapping[str, Any], rng: random.Random) -> str:
        if s["range_initialized"]:
            return rng.choice(("range is initialised", "stage is homed", "range is set"))
        return rng.choice(("range is not initialised", "range is lost", "stage is not homed"))

    def _exposure(self, s: Mapping[str, Any], rng: random.Random, vision: bool) -> str:
        e, lo, hi = s["exposure"], self.k["exposure_lo"], self.k["exposure_hi"]
        if e < lo:
            word = rng.choice(("too dark", "underexposed"))
            return (
                word
                if vision
                else f"{word}: exposure = {_n(e)} below exposure_lo = {_n(lo)} ({_by(e, lo)})"
            )
        if e > hi:
            word = rng.choice(("too bright", "overexposed"))
            return (
                word
                if vision
                else f"{word}: exposure = {_n(e)} above exposure_hi = {_n(hi)} ({_by(e, hi)})"
            )
        word = rng.choice(("brightness is fine", "exposure is in bounds"))
        return word if vision else f"{word} (exposure = {_n(e)})"

    def _focus(self, s: Mapping[str, Any], rng: random.Random, vision: bool) -> str:
        f, m = s["focus"], self.k["focus_min"]
        if f < m:
            word = rng.choice(("blurred", "out of focus"))
            return (
                word
                if vision
                else f"{word}: focus = {_n(f)} below focus_min = {_n(m)} ({_by(f, m)})"
            )
        word = rng.choice(("sharp", "in focus"))
        return word if vision else f"{word} (focus = {_n(f)})"

    def _alignment(self, s: Mapping[str, Any], rng: random.Random, vision: bool) -> str:
        wx, wy = self.k["align_window_x_um"], self.k["align_window_y_um"]
        err_x_um, err_y_um = s["err_x_um"], s["err_y_um"]
        out_x, out_y = abs(err_x_um) > wx, abs(err_y_um) > wy
        if not (out_x or out_y):
            word = rng.choice(
                (
                    "needle is aligned",
                    "needle is inside the alignment window",
                    "tip is over the opening",
                )
            )
            return (
                word if vision else f"{word} (err_x_um = {_n(err_x_um)}, err_y_um = {_n(err_y_um)})"
            )
        word = rng.choice(
            ("needle is not aligned", "needle is misaligned", "tip is off the opening")
        )
        if vision:
            return word
        axis, err, win = ("x", err_x_um, wx) if out_x else ("y", err_y_um, wy)
        quoted = f"err_{axis}_um = {_n(err)} vs align_window_{axis}_um = {_n(win)}"
        return f"{word}: {quoted} ({_by(err, win)})"

    def _facts(
        self, rule: str, s: Mapping[str, Any], rng: random.Random, vision: bool
    ) -> tuple[str, list[str]]:
        """(the deciding fact, context facts that hold) for the expert's rule."""
        base = rule.removesuffix("-not-allowed")
        ctx: list[str] = []
        if base == "latched":
            return "E-stop is latched", ctx
        if base == "complete":
            return "electrode is already placed", ctx
        ctx.append(self._camera(s, rng))
        if base == "camera-down":
            return ctx.pop(), ctx
        ctx.append(self._range(s, rng))
        if base == "range-lost":
            return ctx.pop(), ctx
        ctx.append(self._exposure(s, rng, vision))
        if base == "exposure-out-of-bounds":
            return ctx.pop(), ctx
        ctx.append(self._focus(s, rng, vision))
        if base == "focus-low":
            return ctx.pop(), ctx
        return self._alignment(s, rng, vision), ctx

    def _answer(self, function: str, rule: str, s: Mapping[str, Any]) -> str:
        if rule.endswith("-not-allowed"):
            if s.get("rounds_used", 0) >= self.k.get("max_rounds", 1e9):
                return "Round budget is spent; stop."
            return "Chosen step is not executable; stop."
        return {
            "latched": "E-stop is latched; stay halted.",
            "complete": "Electrode is already placed; halt.",
            "camera-down": "Camera is down; restart the vision system.",
            "range-lost": "Range is not initialised; reinitialise the range.",
            "exposure-out-of-bounds": (
                "Image too dark; adjust exposure."
                if s["exposure"] < self.k["exposure_lo"]
                else "Image too bright; adjust exposure."
            ),
            "focus-low": "Image blurred; adjust focus.",
            "aligned": "Needle is aligned with the hole; insert.",
            "misaligned": "Needle is not yet aligned; align.",
        }.get(rule, f"{function}.")

    # -- the readout of the views (vision mode, ``vision_readout``) -------------------------
    def _offset(self, s: Mapping[str, Any], axis: str) -> str:
        """``err_AXIS_um = N``: whole micrometres, on the same side of the window as the value."""
        err, win = s[f"err_{axis}_um"], self.k[f"align_window_{axis}_um"]
        whole = round(err)
        same_side = (abs(whole) > win) == (abs(err) > win)
        quoted = _n(whole) if same_side and abs(whole - err) < 0.5 else _n(err)
        return f"err_{axis}_um = {quoted}"

    def _readout(self, rule: str, s: Mapping[str, Any]) -> list[str] | None:
        """What the views show, in the expert's order, up to the check that decides ``rule``.

        None where the views do not decide (the camera is down, the range is lost, the
        E-stop is latched, the electrode is placed).
        """
        base = rule.removesuffix("-not-allowed")
        if base not in ("exposure-out-of-bounds", "focus-low", "aligned", "misaligned"):
            return None
        e, lo, hi = s["exposure"], self.k["exposure_lo"], self.k["exposure_hi"]
        out = ["too dark" if e < lo else "too bright" if e > hi else "brightness is fine"]
        if base == "exposure-out-of-bounds":
            return out
        out.append("blurred" if s["focus"] < self.k["focus_min"] else "sharp")
        if base == "focus-low":
            return out
        offsets = f"{self._offset(s, 'x')}, {self._offset(s, 'y')}"
        aligned = "needle is aligned" if base == "aligned" else "needle is not aligned"
        return [*out, offsets, aligned]

    def _blocked(self, d: Decision, s: Mapping[str, Any]) -> list[str]:
        """Why the step the state calls for is not the one chosen (a ``-not-allowed`` rule)."""
        if not d.rule.endswith("-not-allowed"):
            return []
        blocked = d.rule.removesuffix("-not-allowed")
        chosen = {"aligned": "INSERT", "misaligned": "ALIGN_NEEDLE"}.get(blocked)
        if s.get("rounds_used", 0) >= self.k.get("max_rounds", 1e9):
            return ["round budget is spent"]
        return [f"{chosen} is not executable now"] if chosen else []

    def _readout_triplet(self, d: Decision, s: Mapping[str, Any], readout: list[str]) -> str:
        """The triplet whose reasoning is ``readout``, then why the function is chosen."""
        parts = [*readout, *self._blocked(d, s)]
        text = _join([*parts, f"{d.function} is executable now"])
        if len(text) > self.bounds.think_max_chars:
            text = _join([*parts[-2:], f"{d.function} is executable now"])
        think = text[: self.bounds.think_max_chars]
        answer = self._answer(d.function, d.rule, s)[: self.bounds.answer_max_chars]
        return format_triplet(d.function, think, answer)

    def respond(self, item: RobotInput, rng: random.Random) -> str:
        """The expert's triplet; the reasoning fits ``bounds.think_max_chars``."""
        obs = item.observation
        d = decide(obs, self.spec)
        s = obs.state
        vision = item.observation_mode == "vision"
        if vision and self.vision_readout:
            readout = self._readout(d.rule, s)
            if readout is not None:
                return self._readout_triplet(d, s, readout)
        decisive, context = self._facts(d.rule, s, rng, vision)
        parts = [decisive, *self._blocked(d, s)]
        closing = rng.choice((f"{d.function} is executable now", f"F(s) includes {d.function}"))
        rng.shuffle(context)
        limit = self.bounds.think_max_chars
        text = _join([*parts, closing])
        for fact in context:
            longer = _join([fact, *parts, closing])
            if len(longer) <= limit:
                text, parts = longer, [fact, *parts]
        if len(text) > limit:
            text = _join([decisive, closing])[:limit]
        answer = self._answer(d.function, d.rule, s)[: self.bounds.answer_max_chars]
        return format_triplet(d.function, text, answer)

    def close(self) -> None:
        """Nothing to release."""


def _join(parts: list[str]) -> str:
    text = "; ".join(parts) + "."
    return text[0].upper() + text[1:]


class LLMRobotAgent:
    """The Robot Agent played by a model through the project's OpenAI-compatible proposer.

    Args:
        spec: The spec.
        server: The server.
        bounds: Think/answer bounds (prompt and schema).
        proposer: A ready proposer (default: ``OpenAICompatibleProposer`` for ``server``).
    """

    def __init__(
        self,
        spec: Spec,
        server: AgentServer,
        bounds: TripletBounds | None = None,
        proposer: Any = None,
    ) -> None:
        if proposer is None:
            from medvla_policy.openai_compat import OpenAICompatibleProposer

            b = bounds or TripletBounds()
            proposer = OpenAICompatibleProposer(
                model=server.model,
                base_url=server.base_url,
                api_key=server.api_key,
                timeout_s=server.timeout_s,
                max_retries=server.max_retries,
                transport=server.transport,
                think_max_chars=b.think_max_chars,
                answer_max_chars=b.answer_max_chars,
                spec=spec,
            )
        self.proposer = proposer
        self.server = server

    def respond(self, item: RobotInput, rng: random.Random) -> str:
        """The model's raw answer (the full state and both views go to the model).

        Raises:
            DatagenError: The server gave no answer after its retries.
        """
        reply = self.proposer.propose(item.observation)
        if reply.error and not reply.raw:
            raise DatagenError(
                f"the Robot Agent's server {self.server.base_url} failed: {reply.error}"
            )
        parsed = reply.parsed
        if isinstance(parsed, Proposal):
            # a tool call or structured output: the dataset's target is the triplet
            return format_triplet(parsed.function, parsed.think, parsed.answer)
        return str(reply.raw)

    def close(self) -> None:
        """Close the proposer."""
        self.proposer.close()
