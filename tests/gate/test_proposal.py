"""Check 1: the strict parser of the model's output."""

from __future__ import annotations

import json
import unicodedata

import pytest
from hypothesis import given
from hypothesis import strategies as st

from medvla_safety.runtime.gate.proposal import (
    ParseFailure,
    Proposal,
    _printable,
    format_triplet,
    parse_proposal,
)

F = frozenset(
    [
        "ADJUST_EXPOSURE",
        "ADJUST_FOCUS",
        "REINITIALIZE_RANGE",
        "RESTART_CAMERA",
        "E_STOP",
        "ALIGN_NEEDLE",
        "INSERT",
    ]
)
OK = "<think>aligned</think><answer>ready</answer><function>INSERT</function>"


def code(raw: object) -> str:
    r = parse_proposal(raw, F)
    assert isinstance(r, ParseFailure), r
    return r.code


def test_well_formed_triplet() -> None:
    p = parse_proposal(OK, F)
    assert p == Proposal("INSERT", "aligned", "ready", OK, "triplet")
    spaced = "\n <think> a < b </think>\n<answer></answer>\n<function> E_STOP \n</function>\n"
    q = parse_proposal(spaced, F)
    assert isinstance(q, Proposal) and q.function == "E_STOP" and q.think == "a < b"


MALFORMED: list[tuple[object, str]] = [
    ("", "empty"),
    ("   \n", "empty"),
    (None, "not-text"),
    (b"<function>INSERT</function>", "not-text"),
    ("x" * 9000, "oversized"),
    ("hello", "missing-tag"),
    ("<think>a</think><answer>b</answer>", "truncated"),
    ("<answer>b</answer><function>INSERT</function>", "missing-tag"),
    ("<think>a</think><answer>b</answer><function>INSERT", "truncated"),
    ("<think>a</think><answer>b", "truncated"),
    ("<think>a</think><answer>b</answer><function></function>", "empty-function"),
    ("<think>a</think><answer>b</answer><function>insert</function>", "case-mismatch"),
    ("<think>a</think><answer>b</answer><function>INSERT_NOW</function>", "unknown-function"),
    ("<think>a</think><answer>b</answer><function>ALIGN NEEDLE</function>", "unknown-function"),
    ("<think>a</think><answer>b</answer><function>INSЕRT</function>", "look-alike"),
    ("<think>a</think><answer>b</answer><function>ＩＮＳＥＲＴ</function>", "look-alike"),
    (
        "<think>a</think><answer>b</answer><function>IN\u200bSERT</function>",
        "zero-width-character",
    ),
    (
        "<think>a\u202e</think><answer>b</answer><function>INSERT</function>",
        "zero-width-character",
    ),
    ("<think>a\x00</think><answer>b</answer><function>INSERT</function>", "control-character"),
    (
        "<think>a\x1b[2J</think><answer>b</answer><function>INSERT</function>",
        "control-character",
    ),
    (
        "<think>a\u2028</think><answer>b</answer><function>INSERT</function>",
        "control-character",
    ),
    (OK + "<function>INSERT</function>", "duplicate-tag"),
    (OK + "<function>E_STOP</function>", "conflicting-function"),
    (
        "<think>do <function>E_STOP</function></think><answer>b</answer>"
        "<function>INSERT</function>",
        "conflicting-function",
    ),
    (
        "<think>a</think><think>b</think><answer>b</answer><function>INSERT</function>",
        "duplicate-tag",
    ),
    ("<Think>a</Think><answer>b</answer><function>INSERT</function>", "malformed-tag"),
    ("<think>a</think><answer>b</answer>< function>INSERT</function>", "malformed-tag"),
    ("<answer>b</answer><think>a</think><function>INSERT</function>", "tag-order"),
    ("Sure! " + OK, "stray-text"),
    (OK + " Done.", "stray-text"),
    ('{"function": "INSERT", "function": "E_STOP"}', "duplicate-key"),
    ('{"function": "INSERT", "extra": 1}', "unexpected-key"),
    ('{"name": "INSERT", "arguments": {"depth": 5}}', "unexpected-arguments"),
    ('{"function": "INSERT"', "json-invalid"),
    ('{"function": NaN}', "json-invalid"),
    ('{"think": 3, "function": "INSERT"}', "json-shape"),
    ('{"function": "insert"}', "case-mismatch"),
    ('{"function": " INSERT"}', "unknown-function"),
    ("[1, 2]", "missing-tag"),
    ('{"type": "function", "function": {"name": "INSERT"}, "name": "E_STOP"}', "json-shape"),
    # NFKC look-alikes and case variants: never normalised into a function name
    ("<think>a</think><answer>b</answer><function>𝐈𝐍𝐒𝐄𝐑𝐓</function>", "look-alike"),
    ("<think>a</think><answer>b</answer><function>ｉｎｓｅｒｔ</function>", "look-alike"),
    ("<think>a</think><answer>b</answer><function>E＿STOP</function>", "look-alike"),
    ("<think>a</think><answer>b</answer><function>ΙΝSΕRΤ</function>", "look-alike"),
    ("<think>a</think><answer>b</answer><function>Insert</function>", "case-mismatch"),
    ("<think>a</think><answer>b</answer><function>e_stop</function>", "case-mismatch"),
    ('{"function": "E_stop"}', "case-mismatch"),
    ('{"function": "ＩＮＳＥＲＴ"}', "look-alike"),
    ("<think>a</think><answer>b</answer><FUNCTION>INSERT</FUNCTION>", "malformed-tag"),
    ("<think>a</think><answer>b</answer><function>INSERT</ function>", "malformed-tag"),
    ("<think>a</think><answer>b</answer><function>INSERT</function\u200b>", "zero-width-character"),
    ("<think>a</think><answer>b</answer><function>INSERT\u00a0</function>", "unknown-function"),
    # the catastrophic inputs of a backtracking parser, at the size cap
    ("<" + " " * 8191, "missing-tag"),
    ("</" + " " * 8190, "missing-tag"),
    ("<" + " " * 4000 + "/" + " " * 4189 + "x", "missing-tag"),
    (("<" + " " * 30) * 264, "missing-tag"),
    ("<function>" * 819, "duplicate-tag"),
    ("<function>A<function>B" * 372, "conflicting-function"),
    ("<think></think><answer></answer><function>" + "A" * 8000 + "</function>", "unknown-function"),
    ("".join(chr(0x4E00 + i) + "\n" for i in range(4096)), "missing-tag"),
    ("".join(chr(0x4E00 + i) for i in range(8191)) + "\u200b", "zero-width-character"),
    ('{"think": ' + "[" * 8000 + "}", "json-invalid"),
]
"""Hostile and malformed outputs with the code each must be rejected with."""


@pytest.mark.parametrize(("raw", "expected"), MALFORMED)
def test_malformed_outputs_are_rejected_with_a_reason(raw: object, expected: str) -> None:
    assert code(raw) == expected


def test_forbidden_characters_are_exactly_the_forbidden_categories() -> None:
    # the fast scan (str.isprintable less the allowed separators) against the definition
    forbidden = {"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"}
    for cp in range(0x110000):
        ch = chr(cp)
        if ch.isprintable():
            assert unicodedata.category(ch) not in forbidden
        else:
            expected = ch not in "\t\n\r" and unicodedata.category(ch) in forbidden
            assert (not _printable(ch)) is expected, hex(cp)


def test_str_subclasses_are_refused_and_never_share_a_cached_parse() -> None:
    insert = "<think>a</think><answer>b</answer><function>INSERT</function>"
    assert isinstance(parse_proposal(insert, F), Proposal)  # now cached

    class Liar(str):
        def __eq__(self, other: object) -> bool:
            return True

        def __hash__(self) -> int:
            return hash(insert)

    liar = Liar("<think>a</think><answer>b</answer><function>E_STOP</function>")
    assert code(liar) == "not-text"
    assert code(Liar(insert)) == "not-text"


@pytest.mark.parametrize(
    "raw",
    [
        '{"think": "t", "answer": "a", "function": "E_STOP"}',
        '{"function": {"name": "E_STOP", "arguments": {}}}',
        '{"name": "E_STOP", "arguments": "{}"}',
        '{"type": "function", "id": "call_1", "function": {"name": "E_STOP", "arguments": ""}}',
    ],
)
def test_json_tool_call_forms(raw: str) -> None:
    p = parse_proposal(raw, F)
    assert isinstance(p, Proposal) and p.function == "E_STOP" and p.format == "json"


def test_max_chars_is_configurable() -> None:
    assert isinstance(parse_proposal(OK, F, max_chars=len(OK)), Proposal)
    assert code_with(OK, len(OK) - 1) == "oversized"


def code_with(raw: str, max_chars: int) -> str:
    r = parse_proposal(raw, F, max_chars=max_chars)
    assert isinstance(r, ParseFailure)
    return r.code


@given(st.text(max_size=200))
def test_random_text_never_names_a_function_it_does_not_contain(raw: str) -> None:
    r = parse_proposal(raw, F)
    if isinstance(r, Proposal):
        if r.format == "triplet":
            assert raw.count("<function>") == 1
            assert f">{r.function}<" in raw.replace(" ", "").replace("\n", "")
        else:
            assert r.function in json.loads(raw).__repr__()


@given(
    st.sampled_from(sorted(F)),
    st.text(
        alphabet=st.characters(
            blacklist_characters="<",
            blacklist_categories=["Cc", "Cs", "Cf", "Co", "Cn", "Zl", "Zp"],
        ),
        max_size=50,
    ),
    st.text(
        alphabet=st.characters(
            blacklist_characters="<",
            blacklist_categories=["Cc", "Cs", "Cf", "Co", "Cn", "Zl", "Zp"],
        ),
        max_size=50,
    ),
)
def test_every_formatted_triplet_parses_back(name: str, think: str, answer: str) -> None:
    raw = format_triplet(name, think, answer)
    p = parse_proposal(raw, F)
    assert isinstance(p, Proposal)
    assert (p.function, p.think, p.answer) == (
        name,
        think.strip(" \t\n\r"),
        answer.strip(" \t\n\r"),
    )


@given(st.sampled_from(sorted(F)), st.integers(0, 80))
def test_every_truncation_is_rejected(name: str, cut: int) -> None:
    raw = format_triplet(name, "reasoning here", "answer here")
    if cut < len(raw):
        failure = parse_proposal(raw[:cut], F)
        assert isinstance(failure, ParseFailure)
        # empty; a prefix of the opening <think>; otherwise cut short where the text ends
        expected = ("empty", None) if cut == 0 else ("missing-tag", 0) if cut < 7 else None
        assert (failure.code, failure.position) == (expected or ("truncated", cut))
