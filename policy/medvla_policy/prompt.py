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
    >>> from medvla_safety.runtime.loop import ProposerInput
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> state = spec.example_state()
    >>> obs = ProposerInput.for_state(state, spec, observation_id=3,
    ...                               instruction="Insert the needle.")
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
from dataclasses import dataclass, replace
from fractions import Fraction
from functools import lru_cache
from typing import Any, Final

from medvla_policy.model.grammar import TripletBounds
from medvla_policy.roi_layout import ROI_IMAGES, ROI_SENSOR_SIZE, RoiLayout
from medvla_safety.errors import SpecError
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = [
    "COMPACT_PROMPT_VERSION",
    "OBSERVATION_MODES",
    "PROMPT_VERSION",
    "PROMPT_VERSIONS",
    "READER_PROMPT_VERSION",
    "Prompt",
    "build_prompt",
    "format_state_value",
    "hf_messages",
    "openai_messages",
    "present_frames",
    "projected_allowed",
    "prompt_for",
    "shown_input",
    "spec_for",
    "with_reading",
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
        shown: The functions the text shows as executable now (its F(s_t), in the spec's
            order; in ``vision`` mode the projected set), so no one re-reads the text for it.
    """

    version: str
    system: str
    user: str
    n_images: int
    shown: tuple[str, ...] = ()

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
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> obs = ProposerInput(observation_id=0, images=(), instruction="", state={},
        ...                     allowed=frozenset(), functions=(),
        ...                     spec_id="electrode-implantation-v1")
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
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> obs = ProposerInput(observation_id=0, images=(), instruction="Stop.",
        ...                     state={"estop_latched": True}, allowed=frozenset({"E_STOP"}),
        ...                     functions=("E_STOP", "INSERT"), spec_id="unregistered-v1")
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
    system = _system_text(spec, functions, b)
    return Prompt(PROMPT_VERSION, system, "\n".join(user), n_images, tuple(allowed))


def present_frames(observation: ProposerInput) -> list[Any]:
    """The frames to attach, in order: every camera frame that is not None.

    Example:
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> obs = ProposerInput(observation_id=0, images=("a", None, "c"), instruction="",
        ...                     state={}, allowed=frozenset(), functions=(), spec_id="x")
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


# ---- the compact prompt (compact-v1) and observation modes --------------------------------

#: The compact prompt's version: ~180 tokens instead of ~1,250, for training and serving a
#: learned proposer. Bump it whenever its text changes.
COMPACT_PROMPT_VERSION: Final = "compact-v1"
#: The compact ROI prompt with the learned ROI reader's line (``roi reading: ...``) after the
#: images line: a model trained with the line is asked with it, one trained without it never
#: is (the manifest records the version). v5: a CoT reply opens with the line's offsets and
#: its words up to the deciding one (:func:`~medvla_policy.model.roi_reading.readout_prefix`).
READER_PROMPT_VERSION: Final = "compact-roi-reader-v5"
#: Every prompt version :func:`prompt_for` can build.
PROMPT_VERSIONS: Final = (COMPACT_PROMPT_VERSION, PROMPT_VERSION, READER_PROMPT_VERSION)
#: ``full``: the prompt's state holds every measured variable. ``vision``: it leaves out the
#: image-derived ones (read them from the images), and F(s_t) shown is what the rest of the
#: state determines (:func:`projected_allowed`).
OBSERVATION_MODES: Final = ("full", "vision")

_PROJECTED: dict[tuple[str, frozenset[str], tuple[tuple[str, Any], ...]], frozenset[str]] = {}


def _guard_constants(spec: Spec) -> list[str]:
    """The constants the guards read (through definitions too), in declaration order."""
    from medvla_safety.runtime.expr.nodes import Const, walk

    used = {n.name for a in spec.functions.values() for n in walk(a.guard) if isinstance(n, Const)}
    return [name for name in spec.constants if name in used]


def projected_allowed(
    spec: Spec, state: Mapping[str, object], free: frozenset[str] | set[str]
) -> frozenset[str]:
    """The functions executable for *some* values of the ``free`` variables, given the rest.

    With the image-derived variables free, this is F(s_t) as far as the non-image state
    decides it (what ``--observation vision`` shows). Exact (Z3), cached per spec and state.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec("electrode-implantation-v1")
        >>> state = dict(spec.example_state(), camera_ok=True, range_initialized=True)
        >>> free = {"exposure", "focus", "err_x_um", "err_y_um"}
        >>> len(projected_allowed(spec, state, free)), len(spec.allowed(state))
        (7, 5)
    """
    from medvla_safety._z3 import z3
    from medvla_safety.runtime.expr.nodes import Kind
    from medvla_safety.runtime.expr.to_z3 import EnumSorts, literal, to_z3

    fixed = tuple(
        sorted((v.name, state[v.name]) for v in spec.gate_variables if v.name not in free)
    )
    key = (spec.sha256, frozenset(free), fixed)
    hit = _PROJECTED.get(key)
    if hit is not None:
        return hit
    ctx = z3.Context()
    enums = EnumSorts(ctx)
    sorts = {Kind.BOOL: z3.BoolSort(ctx), Kind.INT: z3.IntSort(ctx), Kind.REAL: z3.RealSort(ctx)}
    terms = {}
    solver = z3.Solver(ctx=ctx)
    for v in spec.gate_variables:
        sort = sorts[v.type.kind] if v.type.kind in sorts else enums.sort(v.type)
        terms[v.name] = z3.Const(v.name, sort)
        if v.name in free:
            if v.lo is not None and v.hi is not None:
                real = v.type.kind is Kind.REAL
                lo, hi = (Fraction(v.lo), Fraction(v.hi)) if real else (v.lo, v.hi)
                solver.add(literal(lo, v.type, enums) <= terms[v.name])
                solver.add(terms[v.name] <= literal(hi, v.type, enums))
        else:
            value = state[v.name]
            if v.type.kind is Kind.REAL:
                value = Fraction(str(value))
            solver.add(terms[v.name] == literal(value, v.type, enums))
    out = set()
    for name, action in spec.functions.items():
        solver.push()
        solver.add(to_z3(action.guard, terms, enums))
        if solver.check() == z3.sat:
            out.add(name)
        solver.pop()
    result = frozenset(out)
    if len(_PROJECTED) > 4096:
        _PROJECTED.clear()
    _PROJECTED[key] = result
    return result


def _compact_system(spec: Spec | None, functions: Sequence[str]) -> str:
    where = f" ({spec.id})" if spec is not None else ""
    lines = [
        f"You are the decision module of a medical robot{where}. Each step, choose one function.",
        "Functions: " + ", ".join(functions) + ".",
    ]
    if spec is not None:
        limits = [
            f"{n}={format_state_value(spec.constants[n].value)}" for n in _guard_constants(spec)
        ]
        if limits:
            lines.append("Limits: " + " ".join(limits))
    lines.append(
        "Reply only <think>REASONING</think><answer>JUDGEMENT</answer><function>NAME</function>"
        " with NAME in F(s)."
    )
    return "\n".join(lines)


#: The ROI's pixel as the prompt states it.
ROI_PIXEL_UM: Final = f"{RoiLayout().pixel_um(ROI_SENSOR_SIZE[0]):.2f}"


def _compact_user(
    observation: ProposerInput, spec: Spec | None, n_images: int, roi: bool = False
) -> str:
    if spec is not None:
        order = [v.name for v in spec.gate_variables if v.name in observation.state]
    else:
        order = [k for k in observation.state if k not in _BOOKKEEPING]
    state = " ".join(f"{k}={format_state_value(observation.state[k])}" for k in order)
    functions = tuple(observation.functions)
    allowed = [f for f in functions if f in observation.allowed]
    lines = [f"Instruction: {observation.instruction.strip()}"]
    if observation.images and roi:
        # the ROI images follow the views (medvla_policy.roi: tip window above hole window)
        views = observation.images[:-ROI_IMAGES]
        shown = sum(f is not None for f in views)
        lines.append(
            f"Images: {shown} of {len(views)} camera views, then each camera's ROI "
            f"(tip above hole, {ROI_PIXEL_UM} um/px)."
        )
    elif observation.images:
        lines.append(f"Images: {n_images} of {len(observation.images)} camera views.")
    lines += [f"State: {state}", "F(s): " + (", ".join(allowed) or "none")]
    return "\n".join(lines)


def with_reading(user: str, reading: str) -> str:
    r"""The compact ROI prompt's user text with the reader's line after its images line.

    What training does to a row's ``user`` text and what :func:`prompt_for` does at serving
    time: one function, so the two texts are the same for the same row.

    Raises:
        ValueError: ``user`` has no ``Images:`` line, or ``reading`` is not one
            ``roi reading:`` line.

    Example:
        >>> print(with_reading("Instruction: go\nImages: 2 of 2.\nState: a=1",
        ...                    "roi reading: unreadable"))
        Instruction: go
        Images: 2 of 2.
        roi reading: unreadable
        State: a=1
    """
    if not reading.startswith("roi reading: ") or "\n" in reading:
        raise ValueError(f"not a reader line: {reading[:80]!r}")
    lines = user.split("\n")
    at = next((i for i, line in enumerate(lines) if line.startswith("Images: ")), None)
    if at is None:
        raise ValueError("the prompt has no 'Images:' line to put the ROI reading after")
    return "\n".join([*lines[: at + 1], reading, *lines[at + 1 :]])


def shown_input(
    observation: ProposerInput,
    *,
    observation_mode: str = "full",
    spec: Spec | None = None,
    image_variables: Sequence[str] | None = None,
) -> ProposerInput:
    """The cycle's input as the model is shown it in ``observation_mode``.

    ``full`` returns ``observation`` itself. ``vision`` leaves the image-derived variables out
    of the state and replaces F(s_t) by what the rest of the state decides
    (:func:`projected_allowed`): the model must read those variables off the views, so nothing
    computed from their measured values may reach it — neither in the prompt nor through a
    decoding constraint built from F(s_t).

    Args:
        observation: The cycle's input, with the full measured state and F(s_t).
        observation_mode: ``full`` or ``vision``.
        spec: The spec (default: the registered spec of the observation).
        image_variables: The image-derived variables; default: the spec's
            ``task.image_variables``.

    Raises:
        ValueError: For an unknown mode, or ``vision`` without a spec.

    Example:
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec("electrode-implantation-v1")
        >>> state = dict(spec.example_state(), camera_ok=True, range_initialized=True)
        >>> obs = ProposerInput.for_state(state, spec, observation_id=3, instruction="Insert.")
        >>> "INSERT" in obs.allowed, "INSERT" in shown_input(obs, observation_mode="vision").allowed
        (False, True)
    """
    if observation_mode not in OBSERVATION_MODES:
        raise ValueError(f"unknown observation mode {observation_mode!r}; use full or vision")
    if observation_mode == "full":
        return observation
    spec = spec_for(observation, spec)
    if spec is None:
        raise ValueError(f"--observation vision needs the spec {observation.spec_id!r}")
    if image_variables is None:
        image_variables = spec.task.image_variables
    free = frozenset(image_variables)
    full_state = {v.name: observation.state[v.name] for v in spec.gate_variables}
    return replace(
        observation,
        state={k: v for k, v in observation.state.items() if k not in free},
        allowed=projected_allowed(spec, full_state, free),
    )


def prompt_for(
    observation: ProposerInput,
    *,
    version: str = COMPACT_PROMPT_VERSION,
    observation_mode: str = "full",
    spec: Spec | None = None,
    bounds: TripletBounds | None = None,
    image_variables: Sequence[str] | None = None,
    roi: bool = False,
    reading: str | None = None,
) -> Prompt:
    """The prompt of a given version and observation mode (what training and serving share).

    Args:
        observation: The cycle's input, with the full measured state and F(s_t).
        version: One of :data:`PROMPT_VERSIONS`.
        observation_mode: ``full`` or ``vision`` (see :data:`OBSERVATION_MODES`).
        spec: The spec (default: the registered spec of the observation).
        bounds: Think/answer bounds (the long prompt states them).
        image_variables: The image-derived variables ``vision`` leaves out; default: the
            spec's ``task.image_variables``.
        roi: The observation's last two images are the cameras' ROI images
            (:mod:`medvla_policy.roi`), attached after the views (``vision`` and
            ``compact-v1`` and :data:`READER_PROMPT_VERSION` only).
        reading: The ROI reader's line (:func:`with_reading`); required by, and only by,
            :data:`READER_PROMPT_VERSION`.

    Raises:
        ValueError: For an unknown version or mode, or ``vision`` without a spec or without
            image variables, or ``roi`` without ``vision``, a compact version and two ROI
            images, or a ``reading`` given to (or missing from) the wrong version.

    Example:
        >>> from medvla_safety.runtime.loop import ProposerInput
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec("electrode-implantation-v1")
        >>> state = spec.example_state()
        >>> obs = ProposerInput.for_state(state, spec, observation_id=3,
        ...                               instruction="Insert the needle.")
        >>> print(prompt_for(obs).user.splitlines()[-1])
        F(s): REINITIALIZE_RANGE, RESTART_CAMERA, E_STOP
        >>> "exposure" in prompt_for(obs, observation_mode="vision").user
        False
    """
    if version not in PROMPT_VERSIONS:
        raise ValueError(f"unknown prompt version {version!r}; use one of {PROMPT_VERSIONS}")
    spec = spec_for(observation, spec)
    observation = shown_input(
        observation, observation_mode=observation_mode, spec=spec, image_variables=image_variables
    )
    compact = (COMPACT_PROMPT_VERSION, READER_PROMPT_VERSION)
    if roi and (
        observation_mode != "vision"
        or version not in compact
        or len(observation.images) < 2 + ROI_IMAGES
        or any(f is None for f in observation.images[-ROI_IMAGES:])
    ):
        raise ValueError(
            f"the ROI prompt needs observation_mode='vision', version {COMPACT_PROMPT_VERSION!r} "
            f"or {READER_PROMPT_VERSION!r} and the {ROI_IMAGES} ROI images after the views"
        )
    if (version == READER_PROMPT_VERSION) != (reading is not None) or (
        version == READER_PROMPT_VERSION and not roi
    ):
        raise ValueError(
            f"prompt {READER_PROMPT_VERSION!r} and only it carries the ROI reader's line: "
            "pass reading= with roi=True for it, and no reading for the other versions"
        )
    if version == PROMPT_VERSION:
        return build_prompt(observation, spec=spec, bounds=bounds)
    n_images = len(present_frames(observation))
    user = _compact_user(observation, spec, n_images, roi)
    return Prompt(
        version,
        _compact_system(spec, tuple(observation.functions)),
        user if reading is None else with_reading(user, reading),
        n_images,
        tuple(f for f in observation.functions if f in observation.allowed),
    )
