"""The state-aware prompt (MedVLA, section II-B), built in one versioned place.

Every model-backed proposer (Hugging Face, OpenAI-compatible servers) asks the same question:
the robot state s_t combined with the user's instruction, and what is executable now,
F(s_t) = ``ProposerInput.allowed``, with the triplet output format. A change to the wording
is a behaviour change: bump :data:`PROMPT_VERSION`, and the replies' ``meta`` says which
version asked.

The system message holds only what does not change between cycles (role, action space,
variables, limits, format) so servers can cache it; the user message holds the cycle: the
instruction, the state and F(s_t).

Example:
    >>> from medvla_safety.loop import ProposerInput
    >>> from medvla_safety.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> state = spec.example_state()
    >>> obs = ProposerInput(3, (), "Insert the needle.", state, spec.allowed(state),
    ...                     spec.function_names, spec.id)
    >>> prompt = build_prompt(obs)
    >>> prompt.version
    'state-aware-v1'
    >>> print(prompt.user.splitlines()[-2])
    Executable now, F(s_t): REINITIALIZE_RANGE, RESTART_CAMERA, E_STOP
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any, Final

from medvla_safety.errors import SpecError
from medvla_safety.loop import ProposerInput
from medvla_safety.spec import Spec, load_spec
from policy.grammar import TripletBounds

__all__ = [
    "PROMPT_VERSION",
    "Prompt",
    "build_prompt",
    "format_state_value",
    "hf_messages",
    "openai_messages",
    "present_frames",
    "spec_for",
]

#: The version of the wording below. Bump it whenever the text a model sees changes.
PROMPT_VERSION: Final = "state-aware-v1"

_BOOKKEEPING: Final = frozenset({"timestamp"})


@dataclass(frozen=True)
class Prompt:
    """One cycle's question to a model.

    Attributes:
        version: :data:`PROMPT_VERSION` when it was built.
        system: The stable part: role, action space, variables, limits and output format.
        user: The cycle: instruction, state s_t and F(s_t).
        n_images: How many camera frames go with it (placed before the user text); frames
            that are None (a camera delivered nothing) are left out and named in the text.
    """

    version: str
    system: str
    user: str
    n_images: int

    @property
    def sha256(self) -> str:
        """Hash of the exact text, for audit records and caches."""
        h = hashlib.sha256()
        for part in (self.version, self.system, self.user, str(self.n_images)):
            h.update(part.encode("utf-8"))
            h.update(b"\x00")
        return h.hexdigest()


@lru_cache(maxsize=32)
def _registered_spec(spec_id: str) -> Spec | None:
    try:
        return load_spec(spec_id)
    except (SpecError, OSError):
        return None


def spec_for(observation: ProposerInput, spec: Spec | None = None) -> Spec | None:
    """The spec describing ``observation``.

    That is ``spec`` when it has the observation's id, else the registered spec of that id,
    else None.

    Example:
        >>> from medvla_safety.loop import ProposerInput
        >>> obs = ProposerInput(0, (), "", {}, frozenset(), (), "electrode-implantation-v1")
        >>> spec_for(obs).id
        'electrode-implantation-v1'
    """
    if spec is not None and spec.id == observation.spec_id:
        return spec
    return _registered_spec(observation.spec_id)


def format_state_value(value: object) -> str:
    """A state value as the prompt shows it: ``true``, ``0.5``, ``-7.25``, ``aligning``.

    Example:
        >>> [format_state_value(v) for v in (True, 0.5, -7.25, 3, "aligning", 1e-9)]
        ['true', '0.5', '-7.25', '3', 'aligning', '0']
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float | Fraction):
        x = float(value)
        if not math.isfinite(x):
            return str(x)
        text = f"{x:.3f}".rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text
    return str(value)


def _system_text(spec: Spec | None, functions: Sequence[str], bounds: TripletBounds) -> str:
    title = f" ({spec.title})" if spec is not None and spec.title else ""
    lines = [
        f"You are the high-level decision module of a precision medical robot{title}.",
        "Each cycle you get the microscope camera views, the task instruction and the robot "
        "state s_t, and you choose exactly one function to execute next.",
        "A safety gate checks every choice: a function that is not executable in s_t is "
        "rejected, the robot stops (E_STOP) and control passes to a human operator. Choose "
        "only from the functions listed as executable now.",
        "",
        "Functions:",
    ]
    for name in functions:
        action = spec.functions.get(name) if spec is not None else None
        if action is not None:
            lines.append(f"- {name} [{action.category}]: {action.description or ''}".rstrip())
        else:
            lines.append(f"- {name}")
    if spec is not None:
        lines += ["", "State variables:"]
        for var in spec.gate_variables:
            unit = f" {var.unit}" if var.unit else ""
            desc = f": {var.description}" if var.description else ""
            lines.append(f"- {var.name} ({var.domain_text()}{unit}){desc}")
        if spec.constants:
            lines += ["", "Limits:"]
            for name, const in spec.constants.items():
                model = spec.model.constants.get(name)
                c_desc = getattr(model, "description", None)
                c_unit = getattr(model, "unit", None)
                text = f"- {name} = {format_state_value(const.value)}"
                text += f" {c_unit}" if c_unit else ""
                text += f": {str(c_desc).strip()}" if c_desc else ""
                lines.append(text)
    lines += [
        "",
        "Answer with exactly one line in this format and nothing else:",
        "<think>REASONING</think><answer>JUDGEMENT</answer><function>NAME</function>",
        f"REASONING: at most {bounds.think_max_chars} characters; JUDGEMENT: at most "
        f"{bounds.answer_max_chars} characters; plain ASCII without '<' or '>'.",
        "NAME: one function that is executable now, spelled exactly as listed.",
    ]
    return "\n".join(lines)


def _state_lines(state: Mapping[str, object], spec: Spec | None) -> list[str]:
    # With a spec, its gate variables in declaration order; without one, every key. Never the
    # loop's bookkeeping (the timestamp changes every cycle and means nothing to the model).
    if spec is not None:
        order = [v.name for v in spec.gate_variables if v.name in state]
    else:
        order = [k for k in state if k not in _BOOKKEEPING]
    out = []
    for name in order:
        unit = ""
        if spec is not None and name in spec.variables and spec.variables[name].unit:
            unit = f" {spec.variables[name].unit}"
        out.append(f"- {name} = {format_state_value(state[name])}{unit}")
    return out


def build_prompt(
    observation: ProposerInput,
    *,
    spec: Spec | None = None,
    bounds: TripletBounds | None = None,
) -> Prompt:
    """The state-aware prompt for one observation.

    Args:
        observation: The cycle's input; its ``allowed`` set is F(s_t).
        spec: The spec, for descriptions and limits. Defaults to the registered spec named by
            ``observation.spec_id``; without one, the prompt names the functions only.
        bounds: The think/answer length bounds the format states (match the grammar's).

    Returns:
        The :class:`Prompt`.

    Example:
        >>> from medvla_safety.loop import ProposerInput
        >>> obs = ProposerInput(0, (), "Stop.", {"estop_latched": True}, frozenset({"E_STOP"}),
        ...                     ("E_STOP", "INSERT"), "unregistered-v1")
        >>> print(build_prompt(obs).user)
        Instruction: Stop.
        State s_t:
        - estop_latched = true
        Executable now, F(s_t): E_STOP
        Not executable now: INSERT
    """
    spec = spec_for(observation, spec)
    b = bounds or TripletBounds()
    functions = tuple(observation.functions)
    allowed = [f for f in functions if f in observation.allowed]
    blocked = [f for f in functions if f not in observation.allowed]
    present = [i for i, frame in enumerate(observation.images) if frame is not None]
    n_images = len(present)
    user: list[str] = [f"Instruction: {observation.instruction.strip()}"]
    if observation.images:
        # Images are numbered in the order they are attached; a missing frame is said so.
        parts = [f"image {k + 1} = camera {i + 1}" for k, i in enumerate(present)]
        parts += [
            f"camera {i + 1}: no frame" for i in range(len(observation.images)) if i not in present
        ]
        user.append(f"Camera views: {', '.join(parts)}.")
    user.append("State s_t:")
    user += _state_lines(observation.state, spec)
    user.append("Executable now, F(s_t): " + (", ".join(allowed) or "none"))
    user.append("Not executable now: " + (", ".join(blocked) or "none"))
    return Prompt(PROMPT_VERSION, _system_text(spec, functions, b), "\n".join(user), n_images)


def present_frames(observation: ProposerInput) -> list[Any]:
    """The frames to attach, in order: every camera frame that is not None.

    Example:
        >>> from medvla_safety.loop import ProposerInput
        >>> obs = ProposerInput(0, ("a", None, "c"), "", {}, frozenset(), (), "x")
        >>> present_frames(obs)
        ['a', 'c']
    """
    return [frame for frame in observation.images if frame is not None]


def hf_messages(prompt: Prompt) -> list[dict[str, Any]]:
    """Chat messages for a Hugging Face processor's chat template (images as placeholders).

    Example:
        >>> p = Prompt(PROMPT_VERSION, "sys", "user", 2)
        >>> [c["type"] for c in hf_messages(p)[1]["content"]]
        ['image', 'image', 'text']
    """
    content: list[dict[str, Any]] = [{"type": "image"} for _ in range(prompt.n_images)]
    content.append({"type": "text", "text": prompt.user})
    return [
        {"role": "system", "content": [{"type": "text", "text": prompt.system}]},
        {"role": "user", "content": content},
    ]


def openai_messages(prompt: Prompt, image_urls: Sequence[str]) -> list[dict[str, Any]]:
    """Chat messages for an OpenAI-compatible server (images as data URLs).

    Example:
        >>> p = Prompt(PROMPT_VERSION, "sys", "user", 1)
        >>> openai_messages(p, ["data:image/png;base64,AAAA"])[1]["content"][0]["type"]
        'image_url'
    """
    if len(image_urls) != prompt.n_images:
        raise ValueError(f"the prompt expects {prompt.n_images} images, got {len(image_urls)}")
    content: list[dict[str, Any]] = [
        {"type": "image_url", "image_url": {"url": url}} for url in image_urls
    ]
    content.append({"type": "text", "text": prompt.user})
    return [
        {"role": "system", "content": prompt.system},
        {"role": "user", "content": content},
    ]
