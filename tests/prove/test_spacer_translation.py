"""Spacer's invariants are translated into the spec's own expression language, or not at all.

The translation covers a closed set of Z3 operators; anything outside it (``mod``, ``div``,
``to_int``, non-linear products) leaves the proof part without an invariant, which the checker
reports as trusted, never as re-checked.
"""

from __future__ import annotations

import itertools
from fractions import Fraction
from typing import Any

import pytest

from medvla_safety._z3 import z3
from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove import spacer as spacer_module
from medvla_safety.analysis.prove.certificate import Certificate, invariant_expr
from medvla_safety.analysis.prove.spacer import Untranslatable, invariant_text
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.expr.to_z3 import EnumSorts
from medvla_safety.runtime.spec import Spec, load_spec
from tests.prove.test_proof_soundness import twins

DOC: dict[str, Any] = {
    "id": "mixed-v1",
    "schema_version": 2,
    "version": "1.0.0",
    "task": {"halt": "STOP", "goal": "GO", "instructions": ["Go."]},
    "state": {
        "n": {"type": "int", "kind": "controlled", "range": [0, 3], "initial": 0},
        "r": {"type": "real", "range": [0.0, 2.0]},
        "ok": {"type": "bool"},
        "mode": {"type": "enum", "kind": "controlled", "values": ["a", "b", "c"], "initial": "a"},
    },
    "functions": {
        "GO": {"category": "action_execution", "requires": "n < 3", "effect": {"n": "n + 1"}},
        "STOP": {"category": "action_execution", "requires": "true", "effect": {"mode": "'c'"}},
    },
    "properties": [{"id": "small", "kind": "invariant", "always": "n <= 3"}],
}


@pytest.fixture(scope="module")
def mixed() -> tuple[Spec, dict[str, Any]]:
    spec = load_spec(DOC)
    t, enums = spec.variables["mode"].type, EnumSorts()
    mode = (enums.sort(t), {m: enums.member(t, m) for m in t.members})
    v = {
        "n": z3.Var(0, z3.IntSort()),
        "r": z3.Var(1, z3.RealSort()),
        "ok": z3.Var(2, z3.BoolSort()),
        "mode": z3.Var(3, mode[0]),
        **{f"mode.{m}": c for m, c in mode[1].items()},
    }
    return spec, v


def _states() -> list[dict[str, Any]]:
    return [
        {"n": n, "r": r, "ok": ok, "mode": m}
        for n, r, ok, m in itertools.product(
            range(-1, 5),
            [Fraction(0), Fraction(1, 3), Fraction(3, 2), Fraction(2)],
            [False, True],
            ["a", "b", "c"],
        )
    ]


def _agree(spec: Spec, term: Any, v: dict[str, Any]) -> str:
    """The translation, checked to mean what the Z3 term means on every state of a grid."""
    text = invariant_text(term, spec)
    typed = invariant_expr(text, spec)
    for s in _states():
        sub = [
            z3.IntVal(s["n"]),
            z3.RealVal(str(s["r"])),
            z3.BoolVal(s["ok"]),
            v[f"mode.{s['mode']}"],
        ]
        want = z3.is_true(z3.simplify(z3.substitute_vars(term, *sub)))
        assert evaluate(typed, s) is want, (text, s)
    return text


def test_the_closed_operators_translate_with_their_meaning(
    mixed: tuple[Spec, dict[str, Any]],
) -> None:
    spec, v = mixed
    n, r, ok, mode = v["n"], v["r"], v["ok"], v["mode"]
    a, b, c = v["mode.a"], v["mode.b"], v["mode.c"]
    terms = [
        z3.And(n >= 0, z3.Or(ok, n <= 2), z3.Not(n == 3)),
        z3.Implies(ok, z3.ToReal(n) + r * 3 - r / 2 <= z3.RealVal("7/2")),
        z3.Xor(ok, n > 1),
        z3.Distinct(n, z3.IntVal(1), z3.IntVal(2)),
        z3.If(ok, n, -n) < 2,
        mode == z3.If(ok, a, z3.If(n > 1, b, c)),
        z3.If(n > 1, b, c) == mode,
        mode.sort().recognizer(1)(mode),
        z3.And(r >= z3.RealVal("-1/3"), z3.BoolVal(True)),
    ]
    texts = [_agree(spec, t, v) for t in terms]
    assert "mode == 'b'" in texts[7] and "|" not in "".join(texts)


@pytest.mark.parametrize(
    "make",
    [
        lambda v: v["n"] % 2 == 0,
        lambda v: v["n"] / 2 == 1,  # integer division
        lambda v: z3.ToInt(v["r"]) == 1,
        lambda v: v["n"] * v["n"] <= 4,  # non-linear: the type checker refuses it
        lambda v: z3.ForAll([z3.Int("k")], z3.Int("k") + v["n"] >= z3.Int("k")),
        lambda v: z3.And(*[v["n"] != i for i in range(2000)]),  # longer than the language allows
    ],
)
def test_an_operator_outside_the_language_is_not_translated(
    mixed: tuple[Spec, dict[str, Any]], make: Any
) -> None:
    spec, v = mixed
    with pytest.raises(Untranslatable):
        invariant_text(make(v), spec)


def test_an_untranslatable_invariant_is_trusted_never_rechecked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    spec = load_spec(twins(False))

    def refuse(e: Any, s: Spec) -> str:
        raise Untranslatable("the spec language has no operator 'mod'")

    monkeypatch.setattr(spacer_module, "invariant_text", refuse)
    report = prove(spec)
    part = report.result("at-5").parts[0]
    assert part.method == "invariant" and part.invariant is None
    result = certify(Certificate.from_report(report), spec)
    assert not result.ok
    assert result.untrusted == ("at-5/main: an invariant proof without an invariant",)
