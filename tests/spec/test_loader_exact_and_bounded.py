"""The loader reads numbers exactly and refuses hostile documents with located errors."""

from __future__ import annotations

import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from medvla_safety import Gate
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.errors import SpecError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.spec import builtin_specs, load_spec, load_spec_text
from medvla_safety.runtime.spec.yaml_source import MAX_ALIAS_VALUES
from tests.conftest import SPEC_PATH, tiny_spec, triplet

WINDOW = "align_window_x_um:\n    value: 7.5\n"
DRIFT_X = "    true_err_x_um: 0.1\n"
DRIFT_RULE_X = "abs(next(true_err_x_um) - true_err_x_um) <= alignment_drift_max_um"


def shipped_with(old: str, new: str, text: str | None = None) -> str:
    text = SPEC_PATH.read_text() if text is None else text
    assert old in text
    return text.replace(old, new, 1)


def no_drift(text: str) -> str:
    """The spec with no needle drift along x: INSERT judged at the decision instant alone.

    Both figures say so (a rate of 0 and no drift per cycle): the loader refuses a spec whose
    environment lets x drift more per cycle than its rate allows.
    """
    text = shipped_with(DRIFT_X, "    true_err_x_um: 0\n", text)
    return shipped_with(DRIFT_RULE_X, DRIFT_RULE_X.replace("alignment_drift_max_um", "0"), text)


def spec_error(text: str) -> SpecError:
    with pytest.raises(SpecError) as info:
        load_spec_text(text, "s.yaml")
    return info.value


# ---- hole 3: numerals are what was written ---------------------------------------------------


def test_a_numeral_is_the_number_written_not_the_nearest_float(tmp_path: Path) -> None:
    # window 8 + 1e-20 plus the 2 um perception bound leaves the 10 um clearance by 1e-20:
    # read as the float 8, the window would prove (with no drift along x to use up the margin)
    text = no_drift(shipped_with(WINDOW, "align_window_x_um:\n    value: 8.00000000000000000001\n"))
    spec = load_spec_text(text, "s.yaml")
    assert spec.constants["align_window_x_um"].value == Fraction("8.00000000000000000001")
    r = prove(spec, only={"insert-only-when-truly-aligned"}).result(
        "insert-only-when-truly-aligned"
    )
    assert r.verdict is Verdict.REFUTED, r.message
    assert r.trace is not None and abs(r.trace.steps[-1].state["true_err_x_um"]) > 10
    # exactly 8 proves: the refutation is the numeral's, not the window's
    at_8 = load_spec_text(no_drift(shipped_with(WINDOW, "align_window_x_um:\n    value: 8.0\n")))
    ok = prove(at_8, only={"insert-only-when-truly-aligned"})
    assert ok.result("insert-only-when-truly-aligned").verdict is Verdict.PROVED
    # the two documents differ, so their identities do too
    assert spec.sha256 != at_8.sha256
    # and at the command line
    p = tmp_path / "s.yaml"
    p.write_text(text)
    out = CliRunner().invoke(app, ["prove", str(p), "-p", "insert-only-when-truly-aligned"])
    assert out.exit_code == 1, out.output
    assert "REFUTED" in out.output


def test_numerals_in_every_place_are_exact() -> None:
    exact = "0.10000000000000000001"
    text = shipped_with(
        "  exposure:\n    type: real\n    range: [0.0, 1.0]",
        f"  exposure:\n    type: real\n    range: [{exact}, 1.0]",
    )
    spec = load_spec_text(text, "s.yaml")
    assert spec.variables["exposure"].lo == Fraction(exact)


@pytest.mark.parametrize(
    ("numeral", "says"),
    [
        (".inf", "not a finite number"),
        ("-.inf", "not a finite number"),
        (".nan", "not a finite number"),
        ("1.0e+400", "larger in magnitude than the largest float"),
        ("'1e400'", "larger in magnitude than the largest float"),
        ("'1e999999999'", "exponent beyond"),
        ("9" * 400, "larger in magnitude than the largest float"),
        ("9" * 5000, "more than 1000 digits"),
    ],
)
def test_numbers_out_of_range_are_located_spec_errors(numeral: str, says: str) -> None:
    # as a range bound (where a quoted one is an expression), and as a constant (where a
    # quoted one is not a number at all)
    for old, new in (
        ("range: [0.0, 1.0]", f"range: [0.0, {numeral}]"),
        (WINDOW, f"align_window_x_um:\n    value: {numeral}\n"),
    ):
        text = shipped_with(old, new)
        err = spec_error(text)
        wanted = "Input should be a valid" if numeral.startswith("'") and old == WINDOW else says
        issue = next(i for i in err.issues if wanted in i.message)
        assert issue.file == "s.yaml"
        line = text[: text.index(numeral)].count("\n") + 1
        assert issue.line == line and issue.column is not None, err


@pytest.mark.parametrize(
    "range_text",
    ["[0.0]", "[0.0, 1.0, 2.0]", "0.5", "[1.0, 0.0]", "[0.0, true]", "{lo: 0}", "[0.0, '']"],
)
def test_malformed_ranges_are_located_spec_errors(range_text: str) -> None:
    text = shipped_with("range: [0.0, 1.0]", f"range: {range_text}")
    err = spec_error(text)
    assert all(i.file == "s.yaml" and i.line is not None for i in err.issues), err


def test_expression_literals_are_bounded_too() -> None:
    text = shipped_with(
        "expr: abs(err_x_um) <= align_window_x_um",
        "expr: abs(err_x_um) <= 1e400",
    )
    err = spec_error(text)
    assert "larger in magnitude" in str(err) and err.issues[0].line is not None


def test_constant_expressions_beyond_float_range_are_refused() -> None:
    text = shipped_with("range: [0.0, 1.0]", "range: [0.0, '1e308 * 10']")
    assert "larger in magnitude" in str(spec_error(text))


def test_a_mapping_source_with_infinity_is_a_spec_error(spec_doc: Any) -> None:
    spec_doc["constants"]["max_rounds"] = float("inf")
    with pytest.raises(SpecError):
        load_spec(spec_doc)


# ---- hole 11: loading is bounded -------------------------------------------------------------

LAUGHS = """\
a: &a [x, x, x, x, x, x, x, x, x, x]
b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]
c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b, *b]
d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c, *c]
e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d, *d]
f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e, *e]
g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f, *f]
h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g, *g]
"""


def test_nested_aliases_are_refused_quickly() -> None:
    start = time.perf_counter()
    err = spec_error(LAUGHS)
    assert time.perf_counter() - start < 2
    issue = err.issues[0]
    assert f"alias expansion exceeds {MAX_ALIAS_VALUES}" in issue.message
    assert issue.file == "s.yaml" and issue.line is not None


def test_recursive_aliases_and_deep_nesting_are_spec_errors() -> None:
    assert "recursive alias" in str(spec_error("a: &a [*a]\n"))
    assert "nested too deeply" in str(spec_error("a: " + "[" * 5000 + "]" * 5000 + "\n"))


def test_a_few_aliases_still_load() -> None:
    text = shipped_with("  exposure_hi: {value: 0.65,", "  exposure_hi: {value: &hi 0.65,")
    text = text.replace(
        "calibrated_exposure_hi: {value: 0.65,", "calibrated_exposure_hi: {value: *hi,"
    )
    assert load_spec_text(text).constants["calibrated_exposure_hi"].value == Fraction(13, 20)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("? [a, b]\n: 1\n", "a key must be a plain name"),
        ("base: &b {x: 1}\nother:\n  <<: *b\n", "merge keys"),
    ],
)
def test_odd_keys_are_spec_errors(text: str, says: str) -> None:
    assert says in str(spec_error(text))


def test_a_document_beyond_the_size_limit_is_refused(tmp_path: Path) -> None:
    big = "# " + "x" * (1 << 20) + "\n"
    assert "larger than" in str(spec_error(big))
    p = tmp_path / "big.yaml"
    p.write_text(big)
    with pytest.raises(SpecError, match="larger than"):
        load_spec(p)


def test_the_registry_does_not_parse_every_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a file on the spec path that would take long to parse costs nothing until asked for
    (tmp_path / "laughs.yaml").write_text("id: laughs-v1\n" + LAUGHS)
    monkeypatch.setenv("MEDVLA_SAFETY_SPEC_PATH", str(tmp_path))
    calls: list[str] = []
    import medvla_safety.runtime.spec.load as load_module

    real = load_module.load_yaml
    monkeypatch.setattr(
        load_module,
        "load_yaml",
        lambda text, file=None: calls.append(str(file)) or real(text, file),
    )
    registry = builtin_specs()
    assert registry["laughs-v1"] == tmp_path / "laughs.yaml"
    assert registry["electrode-implantation-v1"].resolve() == SPEC_PATH.resolve()
    assert calls == []
    spec = load_spec("electrode-implantation-v1")
    assert spec.id == "electrode-implantation-v1" and len(calls) == 1
    with pytest.raises(SpecError, match="alias expansion"):
        load_spec("laughs-v1")


# ---- hole 2: no real controlled variables ----------------------------------------------------

REAL_COUNTER = tiny_spec(
    "real-counter",
    {"x": {"type": "real", "kind": "controlled", "range": [0, 1], "initial": 0.1}},
    {
        "STEP": {"requires": "x < 0.3", "effect": {"x": "x + 0.2"}},
        "NEVER": {"requires": "x == 0.3"},
    },
    halt="STEP",
    goal="STEP",
)


def test_real_controlled_variables_are_refused_with_a_located_error() -> None:
    # exact: 0.1 + 0.2 == 0.3 enables NEVER; in floats it is 0.30000000000000004 and does not
    text = yaml.safe_dump(REAL_COUNTER, sort_keys=False)
    err = spec_error(text)
    issue = next(i for i in err.issues if "cannot be real" in i.message)
    assert (
        issue.path == "state.x.type" and issue.line == text.splitlines().index("    type: real") + 1
    )
    assert issue.hint is not None and "int" in issue.hint
    with pytest.raises(SpecError, match="cannot be real"):
        load_spec(REAL_COUNTER)


def test_the_shipped_spec_still_loads_its_controlled_variables(spec: Any) -> None:
    kinds = {v.name: v.type.kind for v in spec.variables.values() if v.kind == "controlled"}
    assert kinds and Kind.REAL not in kinds.values()


# ---- hole 5: ints beyond 2**53 are judged exactly --------------------------------------------

BIG = 2**54 + 1  # no float equals it; the float below is 2**54

HUGE_INTS = tiny_spec(
    "huge-ints",
    {"x": {"type": "real", "range": [0, f"{BIG} + 2.5"]}},
    {
        "STOP": {"category": "safety_control", "requires": "true"},
        "GO": {"requires": f"not (x <= {BIG})"},
        "AT": {"requires": f"x == {BIG}"},
        "OFF": {"requires": f"x != {BIG}"},
    },
    halt="STOP",
    goal="GO",
)


def test_ints_beyond_2_53_are_judged_exactly_at_the_gate() -> None:
    spec = load_spec(HUGE_INTS)

    def allowed(x: int | float, fn: str) -> bool:
        gate = Gate.from_spec(spec, allow_unverified=True)  # fresh: a refusal may halt a gate
        return gate.check({"x": x, "timestamp": time.time()}, triplet(fn)).allowed

    # x = 2**54 + 1 is not above itself: GO must be refused (through floats it was allowed)
    assert not allowed(BIG, "GO")
    assert allowed(BIG + 1, "GO")
    # and the domain [0, 2**54 + 3.5] is judged exactly too: 2**54 + 3 is in, + 4 is out
    assert allowed(BIG + 2, "GO") and not allowed(BIG + 3, "GO")
    assert allowed(BIG, "AT") and not allowed(BIG, "OFF")
    assert not allowed(BIG - 1, "AT") and allowed(BIG - 1, "OFF")
    # floats keep their exact meaning: the float 2**54 is below BIG, 2**54 + 4 above it
    assert not allowed(float(2**54), "GO") and not allowed(float(2**54 + 4), "GO")
    assert not allowed(float(2**54), "AT")
