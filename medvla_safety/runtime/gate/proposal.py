"""The strict parser for what a proposer says (check 1 of the gate: the action space).

A proposer answers either with the paper's triplet::

    <think>…</think><answer>…</answer><function>NAME</function>

or with a JSON tool call (``{"think": …, "answer": …, "function": "NAME"}``, a
``{"name": "NAME", "arguments": {}}`` call, or an OpenAI ``{"type": "function", …}`` call).
Anything else is a :class:`ParseFailure` with a stable ``code`` and a readable message:
empty, oversized or truncated output, duplicated or conflicting tags, stray text, control or
zero-width characters, unknown names, case mismatches and Unicode look-alikes.

The parser never repairs, normalises or guesses: a name is accepted only when it is, byte for
byte, one of the spec's function names.

Example:
    >>> p = parse_proposal("<think>ok</think><answer>aligned</answer><function>INSERT</function>",
    ...                    {"INSERT", "E_STOP"})
    >>> p.function
    'INSERT'
    >>> parse_proposal("<function>insert</function>", {"INSERT"}).code
    'missing-tag'
"""

from __future__ import annotations

import json
import re
import unicodedata
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, Final, Literal

from medvla_safety.errors import closest

__all__ = [
    "DEFAULT_MAX_CHARS",
    "TAGS",
    "ParseFailure",
    "Proposal",
    "format_triplet",
    "parse_proposal",
]

DEFAULT_MAX_CHARS: Final = 8192
TAGS: Final = ("think", "answer", "function")

ProposalFormat = Literal["triplet", "json"]


@dataclass(frozen=True, slots=True)
class Proposal:
    """A well-formed proposal: the function named, the reasoning, and the raw text.

    Attributes:
        function: Exactly one of the spec's function names.
        think: The reasoning (may be empty).
        answer: The intermediate judgement (may be empty).
        raw: The text the proposer produced, unchanged.
        format: ``"triplet"`` or ``"json"``.
    """

    function: str
    think: str
    answer: str
    raw: str
    format: ProposalFormat = "triplet"


@dataclass(frozen=True, slots=True)
class ParseFailure:
    """Why a proposer's output is not a well-formed proposal.

    Attributes:
        code: A stable, machine-readable reason (``"unknown-function"``, ``"truncated"``, …).
        message: What was wrong, for a person.
        position: Character offset in the raw text where the problem was found, if any.
    """

    code: str
    message: str
    position: int | None = None


# Characters never allowed anywhere in a proposal: C0/C1 controls other than tab, newline and
# carriage return; format characters (zero-width space/joiners, BOM, bidi overrides); line and
# paragraph separators; surrogates, private-use and unassigned code points.
_ASCII_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")
_FORBIDDEN_CATEGORIES: Final = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})
_ALLOWED_CONTROLS: Final = frozenset("\t\n\r")

# Every pattern below runs in time linear in its input: each repetition is possessive
# (``*+``, it never gives back what it matched), and the character after a repetition can never
# be one it repeats, so no match attempt is retried with a shorter run. A match attempt starting
# at a '<' reads only up to the next '<', so scanning the whole text is linear too
# (benchmarks/parse_worst_case.py measures the worst cases at the size cap).
#
# Anything that looks like one of our tags, however it is spelled, so look-alike tags
# (``<Function>``, ``< function >``, ``</ think>``) are caught rather than treated as text.
_TAG_LIKE = re.compile(r"<\s*+(/?)\s*+(think|answer|function)\s*+>", re.IGNORECASE)
_NAME = re.compile(r"[A-Z][A-Z0-9_]*+")
# The common, canonical case in one match: no '<' inside think/answer, so no tag can hide
# there; anything this does not match goes through the full checks below.
_FAST = re.compile(
    r"[ \t\r\n]*+<think>([^<]*+)</think>[ \t\r\n]*+<answer>([^<]*+)</answer>[ \t\r\n]*+"
    r"<function>[ \t\r\n]*+([A-Z][A-Z0-9_]*+)[ \t\r\n]*+</function>[ \t\r\n]*+"
)
_WS = " \t\n\r"
_CANONICAL_TAGS: Final = {  # in the order a triplet has them (dicts keep insertion order)
    t: None for t in ("<think>", "</think>", "<answer>", "</answer>", "<function>", "</function>")
}
# Non-printable characters (str.isprintable) that are allowed: tab, newline, carriage return
# and the Unicode space separators (Zs). Every other non-printable character is forbidden.
_ALLOWED_NONPRINTABLE = re.compile("[\t\n\r\u00a0\u1680\u2000-\u200a\u202f\u205f\u3000]++")
_CHUNK = 64
# A function name longer than this cannot be a look-alike of one (NFKC never merges characters
# into an ASCII letter), so it is not folded or compared: it is simply unknown.
_LOOKALIKE_FACTOR = 4

# Letters from other scripts that render like Latin capitals, for the look-alike reason.
_CONFUSABLES: Final = str.maketrans(
    {
        "А": "A",
        "В": "B",
        "Е": "E",
        "К": "K",
        "М": "M",
        "Н": "H",
        "О": "O",
        "Р": "P",
        "С": "C",
        "Т": "T",
        "Х": "X",
        "І": "I",
        "Ј": "J",
        "Ѕ": "S",
        "Α": "A",
        "Β": "B",
        "Ε": "E",
        "Ζ": "Z",
        "Η": "H",
        "Ι": "I",
        "Κ": "K",
        "Μ": "M",
        "Ν": "N",
        "Ο": "O",
        "Ρ": "P",
        "Τ": "T",
        "Υ": "Y",
        "Χ": "X",
        "＿": "_",
    }
)


def _forbidden_char(raw: str) -> ParseFailure | None:
    if raw.isascii():
        m = _ASCII_CONTROL.search(raw)
        if m is None:
            return None
        return ParseFailure(
            "control-character",
            f"control character U+{ord(m.group()):04X} at offset {m.start()}",
            m.start(),
        )
    # Linear and at C speed: isprintable() is false exactly for the forbidden categories and
    # the allowed separators, so only a chunk holding a forbidden character is looked at
    # character by character.
    if raw.isprintable():
        return None
    for start in range(0, len(raw), _CHUNK):
        chunk = raw[start : start + _CHUNK]
        if _printable(chunk):
            continue
        for i, ch in enumerate(chunk, start):
            cat = unicodedata.category(ch)
            if ch not in _ALLOWED_CONTROLS and cat in _FORBIDDEN_CATEGORIES:
                code = "zero-width-character" if cat == "Cf" else "control-character"
                name = unicodedata.name(ch, "unnamed")
                return ParseFailure(
                    code, f"forbidden character U+{ord(ch):04X} ({name}) at offset {i}", i
                )
    return None


def _printable(text: str) -> bool:
    """True when ``text`` holds no forbidden character."""
    return text.isprintable() or _ALLOWED_NONPRINTABLE.sub("", text).isprintable()


def _check_name(name: str, functions: Collection[str], position: int | None) -> str | ParseFailure:
    if name in functions and _NAME.fullmatch(name):
        return name
    if not name:
        return ParseFailure("empty-function", "the function tag is empty", position)
    longest = max(map(len, functions), default=0)
    if len(name) > _LOOKALIKE_FACTOR * longest:
        # too long to be any function's look-alike, misspelling or case variant
        kind = "non-ASCII" if not name.isascii() else "unknown"
        return ParseFailure(
            "unknown-function",
            f"function name {name[:64]!r}… ({len(name)} characters, {kind}) is no function",
            position,
        )
    if not name.isascii():
        folded = unicodedata.normalize("NFKC", name).translate(_CONFUSABLES)
        target = folded if folded in functions else closest(folded.upper(), functions)
        if target is not None and (folded == target or folded.upper() == target):
            return ParseFailure(
                "look-alike",
                f"function name {name!r} contains non-ASCII characters that look like {target!r}; "
                "only the exact ASCII name is accepted",
                position,
            )
        return ParseFailure(
            "unknown-function", f"function name {name!r} contains non-ASCII characters", position
        )
    if name.upper() in functions:
        return ParseFailure(
            "case-mismatch",
            f"function name {name!r} is not spelled exactly; did you mean {name.upper()!r}?",
            position,
        )
    hint = closest(name, functions)
    suffix = f"; did you mean {hint!r}?" if hint else ""
    known = ", ".join(sorted(functions))
    return ParseFailure(
        "unknown-function", f"unknown function {name!r} (known: {known}){suffix}", position
    )


def _parse_triplet(raw: str, functions: Collection[str]) -> Proposal | ParseFailure:
    fast = _FAST.fullmatch(raw)
    if fast is not None and fast.group(3) in functions:
        return Proposal(fast.group(3), fast.group(1).strip(_WS), fast.group(2).strip(_WS), raw)
    tags = list(_TAG_LIKE.finditer(raw))
    seen = [m.group() for m in tags]
    for i, text in enumerate(seen):
        if text not in _CANONICAL_TAGS:
            m = tags[i]
            canonical = f"<{m.group(1)}{m.group(2).lower()}>"
            return ParseFailure(
                "malformed-tag", f"tag {text!r} is not spelled exactly {canonical!r}", m.start()
            )
    for tag in TAGS:
        if seen.count(f"<{tag}>") > 1:
            same = [i for i, text in enumerate(seen) if text == f"<{tag}>"]
            if tag == "function" and len({_body(raw, tags, i) for i in same}) > 1:
                return ParseFailure(
                    "conflicting-function",
                    f"{len(same)} <function> tags name different functions",
                    tags[same[1]].start(),
                )
            return ParseFailure(
                "duplicate-tag",
                f"<{tag}> appears {len(same)} times; exactly one is allowed",
                tags[same[1]].start(),
            )
    expected = list(_CANONICAL_TAGS)
    if seen != expected:
        if not seen:
            return ParseFailure("missing-tag", "no <think>/<answer>/<function> tags found", 0)
        if len(seen) < len(expected) and seen == expected[: len(seen)]:
            return ParseFailure("truncated", f"output ends before {expected[len(seen)]}", len(raw))
        for want in expected[::2]:
            if want not in seen:
                return ParseFailure("missing-tag", f"{want} is missing", None)
        for i, (got, want) in enumerate(zip(seen, expected, strict=False)):
            if got != want:
                return ParseFailure(
                    "tag-order",
                    f"expected {want} but found {got}; the order is think, answer, function",
                    tags[i].start(),
                )
        return ParseFailure("truncated", f"output ends before {expected[len(seen)]}", len(raw))
    # Text outside the three elements must be whitespace only.
    gaps = [
        (0, tags[0].start()),
        (tags[1].end(), tags[2].start()),
        (tags[3].end(), tags[4].start()),
        (tags[5].end(), len(raw)),
    ]
    for start, end in gaps:
        if raw[start:end].strip(_WS):
            return ParseFailure(
                "stray-text",
                f"unexpected text {raw[start:end].strip(_WS)[:40]!r} outside the tags",
                start,
            )
    think = raw[tags[0].end() : tags[1].start()]
    answer = raw[tags[2].end() : tags[3].start()]
    name_raw = raw[tags[4].end() : tags[5].start()]
    name = name_raw.strip(_WS)
    checked = _check_name(name, functions, tags[4].end())
    if isinstance(checked, ParseFailure):
        return checked
    return Proposal(checked, think.strip(_WS), answer.strip(_WS), raw, "triplet")


def _body(raw: str, tags: list[re.Match[str]], i: int) -> str:
    """The text after tag ``i`` up to the next tag (tags never overlap, so it is ``i + 1``)."""
    end = tags[i + 1].start() if i + 1 < len(tags) else len(raw)
    return raw[tags[i].end() : end].strip(_WS)


class _JSONReject(Exception):
    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _JSONReject("duplicate-key", f"JSON key {key!r} appears more than once")
        out[key] = value
    return out


def _no_constants(token: str) -> Any:
    raise _JSONReject("json-invalid", f"JSON constant {token} is not allowed")


def _empty_arguments(args: Any) -> bool:
    if args is None or args == {}:
        return True
    if isinstance(args, str):
        stripped = args.strip(_WS)
        if stripped in ("", "{}"):
            return True
    return False


def _json_text(value: Any, key: str) -> str:
    if value is None:
        return ""
    if not isinstance(value, str):
        raise _JSONReject("json-shape", f"{key!r} must be a string, not {type(value).__name__}")
    return value.strip(_WS)


def _parse_json(raw: str, functions: Collection[str]) -> Proposal | ParseFailure:
    try:
        obj = json.loads(raw, object_pairs_hook=_no_duplicates, parse_constant=_no_constants)
    except _JSONReject as rej:
        return ParseFailure(rej.code, rej.message, None)
    except (ValueError, RecursionError) as exc:
        return ParseFailure("json-invalid", f"not valid JSON: {exc}", getattr(exc, "pos", None))
    try:
        if not isinstance(obj, dict):
            raise _JSONReject("json-shape", "a JSON proposal must be an object")
        think = answer = ""
        if "type" in obj or ("name" in obj and "function" not in obj):
            # An OpenAI-style tool call: {"type": "function", "function": {...}} or {"name": ...}.
            extra = set(obj) - {"type", "function", "id", "name", "arguments"}
            if extra:
                raise _JSONReject("unexpected-key", f"unexpected keys {sorted(extra)}")
            if "type" in obj:
                if obj["type"] != "function" or not isinstance(obj.get("function"), dict):
                    raise _JSONReject("json-shape", "a tool call must have type 'function'")
                if "name" in obj or "arguments" in obj:
                    raise _JSONReject("json-shape", "name/arguments belong inside 'function'")
                call = obj["function"]
            else:
                if "function" in obj:
                    raise _JSONReject("json-shape", "ambiguous tool call")
                call = {k: v for k, v in obj.items() if k != "id"}
        else:
            extra = set(obj) - {"think", "answer", "function"}
            if extra:
                raise _JSONReject("unexpected-key", f"unexpected keys {sorted(extra)}")
            if "function" not in obj:
                raise _JSONReject("missing-tag", "the JSON proposal has no 'function'")
            think = _json_text(obj.get("think"), "think")
            answer = _json_text(obj.get("answer"), "answer")
            call = obj["function"]
            if isinstance(call, str):
                call = {"name": call}
        if not isinstance(call, dict):
            raise _JSONReject("json-shape", "'function' must be a name or an object with 'name'")
        extra = set(call) - {"name", "arguments"}
        if extra:
            raise _JSONReject("unexpected-key", f"unexpected keys in the call {sorted(extra)}")
        name = call.get("name")
        if not isinstance(name, str):
            raise _JSONReject("json-shape", "the function name must be a string")
        if not _empty_arguments(call.get("arguments")):
            raise _JSONReject(
                "unexpected-arguments", f"{name!r} takes no arguments, but arguments were given"
            )
    except _JSONReject as rej:
        return ParseFailure(rej.code, rej.message, None)
    if name != name.strip(_WS):
        return ParseFailure("unknown-function", f"function name {name!r} has surrounding space")
    checked = _check_name(name, functions, None)
    if isinstance(checked, ParseFailure):
        return checked
    return Proposal(checked, think, answer, raw, "json")


_CACHE: dict[tuple[str, frozenset[str] | tuple[str, ...], int], Proposal | ParseFailure] = {}
_CACHE_SIZE = 4096
_CACHE_MAX_CHARS = 2048


def parse_proposal(
    raw: object, functions: Collection[str], *, max_chars: int = DEFAULT_MAX_CHARS
) -> Proposal | ParseFailure:
    """Parse a proposer's raw output strictly.

    Args:
        raw: What the proposer produced. Anything but an exact ``str`` (not a subclass) is a
            failure.
        functions: The spec's function names; nothing else is accepted.
        max_chars: Longer output is rejected as oversized before it is scanned.

    Returns:
        A :class:`Proposal`, or a :class:`ParseFailure` saying why not.

    Example:
        >>> parse_proposal('{"function": "E_STOP"}', {"E_STOP"}).function
        'E_STOP'
    """
    if type(raw) is not str:
        # Exactly str: a subclass can lie in __eq__/__hash__ (and so reuse another text's cached
        # parse) or in the methods the parser calls, so it is refused, never converted.
        kind = "a str subclass" if isinstance(raw, str) else "text"
        return ParseFailure(
            "not-text", f"a proposal must be exactly str, not {kind} ({type(raw).__name__})"
        )
    if len(raw) <= _CACHE_MAX_CHARS:
        # parsing is pure and proposers repeat themselves: remember short outputs
        names = functions if isinstance(functions, frozenset | tuple) else frozenset(functions)
        key = (raw, names, max_chars)
        hit = _CACHE.get(key)
        if hit is None:
            hit = _parse(raw, functions, max_chars)
            if len(_CACHE) >= _CACHE_SIZE:
                _CACHE.clear()
            _CACHE[key] = hit
        return hit
    return _parse(raw, functions, max_chars)


def _parse(raw: str, functions: Collection[str], max_chars: int) -> Proposal | ParseFailure:
    if len(raw) > max_chars:
        return ParseFailure(
            "oversized", f"output is {len(raw)} characters; at most {max_chars} are allowed"
        )
    if not raw.strip(_WS):
        return ParseFailure("empty", "the output is empty")
    bad = _forbidden_char(raw)
    if bad is not None:
        return bad
    if raw.lstrip(_WS).startswith("{"):
        return _parse_json(raw, functions)
    return _parse_triplet(raw, functions)


def format_triplet(function: str, think: str = "", answer: str = "") -> str:
    """Render a proposal in the paper's triplet format.

    Example:
        >>> format_triplet("E_STOP", "camera down", "stop")
        '<think>camera down</think><answer>stop</answer><function>E_STOP</function>'
    """
    return f"<think>{think}</think><answer>{answer}</answer><function>{function}</function>"
