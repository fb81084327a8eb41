"""Every backend agrees on the shared table; every backend handles every typed node."""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import pytest
import z3

from medvla_safety.runtime.expr import TYPED_NODES, compile_predicate, compile_value
from medvla_safety.runtime.expr import reference as evaluate_mod
from medvla_safety.runtime.expr import text as text_mod
from medvla_safety.runtime.expr.nodes import BOOL, Kind, Type, walk
from medvla_safety.runtime.expr.reference import evaluate, exact
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.expr.to_z3 import EnumSorts, literal, to_z3
from tests.expr.examples import ENV, EXAMPLES, SCOPE


def typed(text: str) -> Any:
    from medvla_safety.runtime.expr.check import _Checker
    from medvla_safety.runtime.expr.parse import Source, parse

    return _Checker(SCOPE, Source(text)).typed(parse(text))


def z3_value(expr: Any, env: dict[str, object]) -> object:
    enums = EnumSorts()
    terms = {}
    for name, info in SCOPE.variables.items():
        terms[name] = literal(exact(env[name]), info.type, enums)
    result = z3.simplify(to_z3(expr, terms, enums))
    t: Type = expr.type
    if t.kind is Kind.BOOL:
        assert z3.is_true(result) or z3.is_false(result)
        return z3.is_true(result)
    if t.kind is Kind.INT:
        return result.as_long()
    if t.kind is Kind.REAL:
        return Fraction(result.as_fraction())
    return str(result.decl().name())


def compiled_value(expr: Any, env: dict[str, object]) -> object:
    if expr.type == BOOL:
        return compile_predicate(expr)(env)
    value = compile_value(expr)(env)
    if isinstance(value, float):
        return Fraction(value)
    return value


@pytest.mark.parametrize(("text", "expected"), EXAMPLES)
def test_reference_evaluator(text: str, expected: object) -> None:
    assert evaluate(typed(text), ENV) == expected


@pytest.mark.parametrize(("text", "expected"), EXAMPLES)
def test_z3_backend(text: str, expected: object) -> None:
    assert z3_value(typed(text), ENV) == expected


@pytest.mark.parametrize(("text", "expected"), EXAMPLES)
def test_compiled_backend(text: str, expected: object) -> None:
    expr = typed(text)
    got = compiled_value(expr, ENV)
    if expr.type.kind is Kind.REAL:
        # a real-valued result is rounded to the nearest float; comparisons are exact
        assert float(got) == float(expected)  # type: ignore[arg-type]
    else:
        assert got == expected


@pytest.mark.parametrize(("text", "expected"), EXAMPLES)
def test_text_roundtrip(text: str, expected: object) -> None:
    expr = typed(text)
    again = typed(to_text(expr))
    assert evaluate(again, ENV) == expected
    assert to_text(again) == to_text(expr)


def test_table_covers_every_typed_node() -> None:
    seen = {type(n) for text, _ in EXAMPLES for n in walk(typed(text))}
    # Def and Enabled need a spec's definitions and guards; they are covered in test_spec.
    from medvla_safety.runtime.expr.nodes import Def, Enabled

    assert set(TYPED_NODES) - seen == {Def, Enabled}


def test_dispatch_tables_cover_every_typed_node() -> None:
    assert set(TYPED_NODES) <= set(evaluate_mod._HANDLERS)
    assert set(TYPED_NODES) <= set(text_mod._HANDLERS)


def test_constant_comparisons_use_directed_rounding() -> None:
    f = compile_predicate(typed("x >= lo"))
    assert "0.35000000000000003" in f.source  # type: ignore[attr-defined]
    assert f({**ENV, "x": 0.35000000000000003}) is True
    assert f({**ENV, "x": 0.35}) is False


@pytest.mark.parametrize("name", ["env:exposure-drift", "9lives", "", "a b"])
def test_any_name_gives_a_compilable_function(name: str) -> None:
    """compile._identifier: a rule id or a label is made a Python identifier."""
    f = compile_predicate(typed("x <= lo"), name)
    assert f(ENV) is True and f.__name__.isidentifier()  # type: ignore[attr-defined]


@pytest.mark.parametrize(("text", "expected"), EXAMPLES)
def test_z3_terms_keep_the_expression_type(text: str, expected: object) -> None:
    """to_z3: an int expression is an Int term, a real one a Real term (ints are converted to
    reals only where the two sides differ, e.g. the branches of an ``if``)."""
    expr = typed(text)
    enums = EnumSorts()
    terms = {n: literal(exact(ENV[n]), i.type, enums) for n, i in SCOPE.variables.items()}
    sort = to_z3(expr, terms, enums).sort()
    want = {Kind.INT: z3.IntSort(), Kind.REAL: z3.RealSort(), Kind.BOOL: z3.BoolSort()}
    assert sort == want.get(expr.type.kind, sort)


def test_a_quoted_name_with_no_enum_to_belong_to_is_a_spec_error() -> None:
    """check._typed: an enum member typed with nothing expected is an error, not a crash."""
    from medvla_safety.errors import SpecError

    for text in ("'aligning'", "if ok then 'x' else 'y'"):
        with pytest.raises(SpecError, match="nothing here says which enum"):
            typed(text)


def test_an_expression_that_is_not_text_is_a_spec_error() -> None:
    """parse.parse: a number where an expression belongs is a clear error."""
    from medvla_safety.errors import SpecError
    from medvla_safety.runtime.expr.parse import parse

    with pytest.raises(SpecError, match="an expression must be text, not int"):
        parse(5)  # type: ignore[arg-type]
