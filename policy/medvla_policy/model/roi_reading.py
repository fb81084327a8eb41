"""The ROI reader's line as text: written, parsed, quoted in a target, put in a row's prompt.

What training and serving share about the learned reader's tokens
(:mod:`medvla_policy.model.roi_reader` computes the numbers): :func:`format_reading` writes the
prompt's line, :func:`parse_reading` reads it back, :func:`readout_prefix` is the reasoning's
opening that quotes its offsets (the training target's, and what the proposer forces at
serving time), :func:`quote_reading` opens a ``--vision-readout`` target with it,
:func:`row_with_reading` gives a dataset row's prompt texts as a reader model is trained on
them and asked. No numpy or torch here.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:
    from medvla_policy.model.roi_reader import RoiReaderModel

__all__ = [
    "ALLOWED_LINE",
    "LIMIT_NAMES",
    "READER_TARGETS",
    "UNREADABLE",
    "VIEW_WORDS",
    "format_reading",
    "parse_reading",
    "quote_reading",
    "reading_limits",
    "readout_prefix",
    "row_reading",
    "row_with_reading",
    "without_allowed",
]

#: What the reader estimates, in the line's order.
READER_TARGETS: Final = ("exposure", "focus", "err_x_um", "err_y_um")
#: The line's text where the ROI cannot be read.
UNREADABLE: Final = "unreadable"


def _fixed(value: float, digits: int) -> str:
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


#: The spec constants the line's words compare with (the expert's readout order).
LIMIT_NAMES: Final = (
    "exposure_lo",
    "exposure_hi",
    "focus_min",
    "align_window_x_um",
    "align_window_y_um",
)


def reading_limits(spec: Any) -> dict[str, float] | None:
    """The spec's limits the line's words are judged against (None: the spec lacks one).

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> reading_limits(load_spec("electrode-implantation-v1"))["focus_min"]
        0.6
    """
    constants = getattr(spec, "constants", None) or {}
    if not all(name in constants for name in LIMIT_NAMES):
        return None
    return {name: float(constants[name].value) for name in LIMIT_NAMES}


def format_reading(
    estimate: Mapping[str, float] | None, limits: Mapping[str, float] | None = None
) -> str:
    """The prompt's reader line for an estimate (None: ``unreadable``).

    The offsets are written exactly as a ``--vision-readout`` target quotes them
    (:func:`quote_reading`), so the model's readout is a copy of the line. With the spec's
    ``limits`` (:func:`reading_limits`) each reading is followed by the words the expert's
    readout uses for it (``too dark`` / ``too bright`` / ``brightness is fine``, ``blurred`` /
    ``sharp``, ``needle is aligned`` / ``needle is not aligned``): the reader's tolerance
    flags, from its estimate and the spec's limits; which function to run stays the model's.

    Example:
        >>> est = {"exposure": 0.4912, "focus": 0.77, "err_x_um": 3.24, "err_y_um": -10.06}
        >>> format_reading(est)
        'roi reading: exposure 0.49; focus 0.77; err_x_um = 3.2, err_y_um = -10.1'
        >>> lim = {"exposure_lo": 0.35, "exposure_hi": 0.65, "focus_min": 0.6,
        ...        "align_window_x_um": 7.5, "align_window_y_um": 17.5}
        >>> format_reading(est, lim)  # doctest: +NORMALIZE_WHITESPACE
        'roi reading: exposure 0.49, brightness is fine; focus 0.77, sharp;
         err_x_um = 3.2, err_y_um = -10.1, needle is aligned'
        >>> format_reading(None)
        'roi reading: unreadable'
    """
    if estimate is None:
        return f"roi reading: {UNREADABLE}"
    e = estimate
    words = ["", "", ""]
    if limits is not None:
        x, lo, hi = e["exposure"], limits["exposure_lo"], limits["exposure_hi"]
        words[0] = ", too dark" if x < lo else ", too bright" if x > hi else ", brightness is fine"
        words[1] = ", blurred" if e["focus"] < limits["focus_min"] else ", sharp"
        inside = (
            abs(e["err_x_um"]) <= limits["align_window_x_um"]
            and abs(e["err_y_um"]) <= limits["align_window_y_um"]
        )
        words[2] = ", needle is aligned" if inside else ", needle is not aligned"
    return (
        f"roi reading: exposure {_fixed(e['exposure'], 2)}{words[0]}; "
        f"focus {_fixed(e['focus'], 2)}{words[1]}; "
        f"err_x_um = {_fixed(e['err_x_um'], 1)}, err_y_um = {_fixed(e['err_y_um'], 1)}{words[2]}"
    )


_NUMBER = r"-?\d+(?:\.\d+)?"
_OFFSETS = re.compile(rf"err_x_um = {_NUMBER}, err_y_um = {_NUMBER}")
_WORDS = r"(?:, ([a-z ]+))?"
_LINE = re.compile(
    rf"roi reading: exposure (-?\d+\.\d\d){_WORDS}; focus (-?\d+\.\d\d){_WORDS}; "
    rf"err_x_um = (-?\d+\.\d), err_y_um = (-?\d+\.\d){_WORDS}"
)
#: The words the line and the expert's readout use for what the views show
#: (:func:`format_reading`'s, the Robot Agent's): a training target's reasoning drops them
#: where the forced opening states them.
VIEW_WORDS: Final = frozenset(
    {
        "too dark",
        "too bright",
        "brightness is fine",
        "blurred",
        "sharp",
        "needle is aligned",
        "needle is not aligned",
    }
)


_Words = tuple[str | None, str | None, str | None]


def _parts(line: str) -> tuple[dict[str, float], _Words] | None:
    """The line's estimate and its three tolerance words (None where it has none)."""
    m = _LINE.fullmatch(line)
    if m is None:
        return None
    g = m.groups()
    words = (g[1], g[3], g[6])
    if any(w is not None and w not in VIEW_WORDS for w in words):
        return None
    values = (g[0], g[2], g[4], g[5])
    return dict(zip(READER_TARGETS, (float(v) for v in values), strict=True)), words


def parse_reading(line: str) -> dict[str, float] | None:
    """The estimate a reader line states (None: ``unreadable`` or not a reader line).

    Example:
        >>> parse_reading("roi reading: exposure 0.49, brightness is fine; focus 0.77, sharp; "
        ...               "err_x_um = 3.2, err_y_um = -10.1, needle is aligned")
        {'exposure': 0.49, 'focus': 0.77, 'err_x_um': 3.2, 'err_y_um': -10.1}
    """
    parts = _parts(line)
    return None if parts is None else parts[0]


def readout_prefix(line: str) -> str | None:
    """The reasoning's forced opening for a reader line: what it says the views show.

    One function for both sides (prompt :data:`~medvla_policy.prompt.READER_PROMPT_VERSION`):
    every CoT training target of a readable row opens with it (:func:`quote_reading`), and the
    ``vlm`` proposer feeds it after the prompt and lets the model write the rest. The opening
    states the line's offsets, then its tolerance words in the expert's order up to the
    check that decides (brightness; if fine, the focus; if sharp, the alignment), the
    expert's own readout, so what a reply says of the views is the reader's by construction
    and its last clause is the view's verdict; which function that calls for, given the
    state's other fields, is the model's. A line without words (a spec without the limits)
    opens with its offsets only. None for ``unreadable`` (or a line that is not the
    reader's): the model writes its whole reply.

    Example:
        >>> readout_prefix("roi reading: exposure 0.50, brightness is fine; focus 0.50, "
        ...                "blurred; err_x_um = 7.6, err_y_um = -2.9, needle is not aligned")
        '<think>ROI: err_x_um = 7.6, err_y_um = -2.9; brightness is fine; blurred;'
        >>> readout_prefix("roi reading: exposure 0.50, brightness is fine; focus 0.90, "
        ...                "sharp; err_x_um = 1.6, err_y_um = -2.9, needle is aligned")
        '<think>ROI: err_x_um = 1.6, err_y_um = -2.9; brightness is fine; sharp; needle is aligned;'
        >>> readout_prefix("roi reading: exposure 0.50; focus 0.90; "
        ...                "err_x_um = 7.6, err_y_um = -2.9")
        '<think>ROI: err_x_um = 7.6, err_y_um = -2.9;'
        >>> readout_prefix("roi reading: unreadable") is None
        True
    """
    parts = _parts(line)
    if parts is None:
        return None
    estimate, words = parts
    x, y = (_fixed(estimate[k], 1) for k in ("err_x_um", "err_y_um"))
    stated = [f"err_x_um = {x}, err_y_um = {y}"]
    for word, fine in zip(words, ("brightness is fine", "sharp", None), strict=True):
        if word is None:
            break
        stated.append(word)
        if word != fine:  # the check that decides: the expert's readout stops there
            break
    return "<think>ROI: " + "".join(f"{part}; " for part in stated)[:-1]


def _unstated(think: str, words: bool) -> list[str]:
    """The reasoning's clauses, less its view clauses (its offsets; with ``words``, its words)."""
    return [
        c
        for c in think.removesuffix(".").split("; ")
        if not _OFFSETS.fullmatch(c) and not (words and c.lower() in VIEW_WORDS)
    ]


def quote_reading(target: str, line: str) -> str:
    """A CoT training target that opens with the reader's :func:`readout_prefix`.

    The training target states what the prompt's line says, not the truth, and it states it
    first, in the text the proposer forces at serving time; the expert's own view clauses
    (the truth's offsets and tolerance words, all of them where the line has words) are
    dropped, the rest is kept (why the function is chosen; the decision is the expert's label), less
    its leading context clauses where the reasoning would pass the grammar's bound
    (:attr:`~medvla_policy.model.grammar.TripletBounds.think_max_chars`). A target without
    reasoning, or an unreadable line, is returned as it is.

    Example:
        >>> quote_reading("<think>Brightness is fine; sharp; err_x_um = 8, err_y_um = -3; "
        ...               "needle is not aligned; ALIGN_NEEDLE is executable now.</think>",
        ...               "roi reading: exposure 0.50, brightness is fine; focus 0.90, sharp; "
        ...               "err_x_um = 7.6, err_y_um = -2.9, needle is not aligned")
        ...   # doctest: +NORMALIZE_WHITESPACE
        '<think>ROI: err_x_um = 7.6, err_y_um = -2.9; brightness is fine; sharp;
         needle is not aligned; ALIGN_NEEDLE is executable now.</think>'
    """
    from medvla_policy.model.grammar import TripletBounds

    prefix, parts = readout_prefix(line), _parts(line)
    if prefix is None or parts is None or not target.startswith("<think>"):
        return target
    think, closing, tail = target[len("<think>") :].partition("</think>")
    if not closing:
        return target
    rest = _unstated(think, words=any(w is not None for w in parts[1]))
    limit = len("<think>") + TripletBounds.think_max_chars
    while True:  # the context the expert adds first goes first; its closing clause stays
        text = " ".join([prefix, "; ".join(rest) + "."]) if rest else prefix
        if len(text) <= limit or len(rest) <= 1:
            return f"{text}</think>{tail}"
        rest = rest[1:]


#: The compact prompt's F(s) line starts so (:func:`without_allowed` drops it).
ALLOWED_LINE: Final = "F(s): "


def without_allowed(user: str) -> str:
    r"""A prompt's user text without its F(s) line: the ablation ``train --no-fs`` trains on.

    Raises:
        ValueError: The text has no F(s) line.

    Example:
        >>> without_allowed("Instruction: go\nState: a=1\nF(s): E_STOP")
        'Instruction: go\nState: a=1'
    """
    lines = user.split("\n")
    kept = [line for line in lines if not line.startswith(ALLOWED_LINE)]
    if len(kept) == len(lines):
        raise ValueError("the prompt has no 'F(s):' line to leave out")
    return "\n".join(kept)


def row_with_reading(
    row: Mapping[str, Any], line: str, *, shows_allowed: bool = True
) -> dict[str, str]:
    """A row's prompt texts as a reader model is trained on them and asked.

    What ``train --roi-reader`` stores for the row, and what ``evaluate`` expects the
    proposer to ask. ``shows_allowed`` False: the prompt without its F(s) line
    (:func:`without_allowed`; ``train --no-fs``).

    Returns:
        ``user`` (the line after the images line), ``prompt_version``
        (:data:`~medvla_policy.prompt.READER_PROMPT_VERSION`), ``prompt_sha256`` and
        ``target`` (:func:`quote_reading`).
    """
    from medvla_policy.prompt import READER_PROMPT_VERSION, Prompt, with_reading

    user = with_reading(str(row["user"]), line)
    if not shows_allowed:
        user = without_allowed(user)
    prompt = Prompt(READER_PROMPT_VERSION, str(row["system"]), user, len(row["images"]))
    return {
        "user": user,
        "prompt_version": READER_PROMPT_VERSION,
        "prompt_sha256": prompt.sha256,
        "target": quote_reading(str(row["target"]), line),
    }


def row_reading(
    reader: RoiReaderModel, row: Mapping[str, Any], limits: Mapping[str, float] | None = None
) -> str:
    """The reader's line for a dataset row: its images and its state (and the spec's limits)."""
    import json

    import numpy as np

    state = json.loads(row["state"]) if isinstance(row["state"], str) else dict(row["state"])
    images = [np.asarray(im.convert("RGB"), dtype=np.uint8) for im in row["images"]]
    return reader.reading(images, state, limits=limits)
