"""The certify step: cvc5 re-checks every PROVED verdict from its own reading of the spec."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.certify.check import run_cvc5
from medvla_safety.analysis.certify.obligations import Obligation
from medvla_safety.analysis.certify.smtlib import Script, Writer, real_literal
from medvla_safety.analysis.prove import SolverOptions, prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import CertificateError
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.spec import Spec, load_spec

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def shipped_cert(spec: Spec) -> Certificate:
    return Certificate.from_report(prove(spec))


def rehash(cert: Certificate) -> Certificate:
    """What a forger does: change the content, then recompute the content hash."""
    return cert.model_copy(update={"content_sha256": cert.computed_hash()})


def with_property(cert: Certificate, pid: str, **update: Any) -> Certificate:
    props = [p.model_copy(update=update) if p.id == pid else p for p in cert.properties]
    return rehash(cert.model_copy(update={"properties": props}))


def test_every_proof_of_the_shipped_spec_is_rechecked(
    spec: Spec, shipped_cert: Certificate
) -> None:
    result = certify(shipped_cert, spec)
    assert result.ok, [(a.obligation.id, a.answer) for a in result.failed] + list(result.untrusted)
    n = len(result.answers)
    assert result.summary() == f"{n}/{n} obligations re-checked by cvc5, 0 trusted"
    covered = {a.obligation.property_id for a in result.answers}
    assert covered == {p.id for p in shipped_cert.properties}
    roles = {a.obligation.role for a in result.answers}
    assert {"base 0", "step k=0", "step k=1", "satisfiable", "recovery within 1"} <= roles
    assert any(r.startswith("no blocked step: ") for r in roles)
    # the step obligations are checked against the proof's core only
    step = next(
        a.obligation
        for a in result.answers
        if a.obligation.id == "insert-only-when-truly-aligned/main/step k=0"
    )
    assert "assume:perception:err_x_um" in {c for p in shipped_cert.properties for c in p.core}
    assert step.expect == "unsat"


def test_the_checker_shares_no_code_with_the_prover_encoding() -> None:
    code = (
        "import sys, medvla_safety.analysis.certify; "
        "bad = [m for m in sys.modules if m == 'z3' or m.startswith('z3.') or m in "
        "('medvla_safety.analysis.prove.encoding', 'medvla_safety.runtime.expr.to_z3', "
        "'medvla_safety._z3')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_forged_core_is_caught(spec: Spec, shipped_cert: Certificate) -> None:
    # claim the INSERT proof needs no perception bound: cvc5 finds the counterexample
    pid = "insert-only-when-truly-aligned"
    prop = next(p for p in shipped_cert.properties if p.id == pid)
    parts = [
        h.model_copy(update={"core": [c for c in h.core if not c.startswith("assume:perception")]})
        for h in prop.parts
    ]
    result = certify(with_property(shipped_cert, pid, parts=parts), spec)
    assert not result.ok
    assert [a.obligation.id for a in result.failed] == [f"{pid}/main/step k=0"]
    assert result.failed[0].answer == "sat"


def test_a_circular_lemma_is_not_trusted(spec: Spec, shipped_cert: Certificate) -> None:
    pid = "phase-tracks-insertion"
    prop = next(p for p in shipped_cert.properties if p.id == pid)
    parts = [h.model_copy(update={"core": [*h.core, f"lemma:{pid}"]}) for h in prop.parts]
    result = certify(with_property(shipped_cert, pid, parts=parts), spec)
    assert not result.ok
    assert any("circular" in u for u in result.untrusted), result.untrusted
    assert result.summary().endswith(" 1 trusted")


def test_a_verdict_without_its_proof_is_not_trusted(spec: Spec, shipped_cert: Certificate) -> None:
    result = certify(with_property(shipped_cert, "estop-latch", parts=[]), spec)
    assert not result.ok and result.untrusted == (
        "estop-latch: the certificate says PROVED but not how",
    )
    half = next(p for p in shipped_cert.properties if p.id == "estop-latch").parts[:1]
    result = certify(with_property(shipped_cert, "estop-latch", parts=half), spec)
    assert not result.ok and "do not cover the property" in result.untrusted[0]


BROKEN: dict[str, tuple[str, Callable[[dict[str, Any]], None]]] = {
    "insert-without-alignment": (
        "insert-only-when-truly-aligned",
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        ),
    ),
    "narrow-margin": (
        "insert-only-when-truly-aligned",
        lambda d: d["constants"]["align_window_x_um"].update(value=8.5),
    ),
    "latch-cleared": (
        "estop-latch",
        lambda d: d["functions"]["E_STOP"].update(
            effect={"estop_latched": "not estop_latched", "rounds_used": "next_round"}
        ),
    ),
    "estop-disabled": (
        "estop-always-enabled",
        lambda d: d["functions"]["E_STOP"].update(requires="not inserted"),
    ),
    "goal-unreachable": (
        "goal-reachable",
        lambda d: d["functions"]["INSERT"]["effect"].update(inserted=False),
    ),
    "no-termination": (
        "bounded-termination",
        lambda d: d["functions"]["ADJUST_FOCUS"]["effect"].pop("rounds_used"),
    ),
    "effect-out-of-domain": (
        "wf:effects-in-domain",
        lambda d: d["functions"]["E_STOP"]["effect"].update(rounds_used="rounds_used + 13"),
    ),
    "blocked-step": (
        "wf:steps-complete",
        lambda d: d["environment"].append({"id": "camera-must-recover", "rule": "next(camera_ok)"}),
    ),
    "camera-never-restarts": (
        "camera-recovers",
        lambda d: d["functions"]["RESTART_CAMERA"]["effect"].pop("camera_ok"),
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_forged_verdict_on_a_broken_spec_is_caught(
    case: str, mutate: Any, shipped_cert: Certificate
) -> None:
    pid, change = BROKEN[case]
    broken = mutate(change)
    report = prove(broken, SolverOptions(timeout_ms=5_000))
    assert report.result(pid).verdict.value == "REFUTED"
    honest = Certificate.from_report(report)
    assert not certify(honest, broken).ok  # a refuted verdict certifies nothing
    # the forger copies the parts the shipped spec's proof had, and says PROVED
    parts = next(p for p in shipped_cert.properties if p.id == pid).parts
    forged = with_property(honest, pid, verdict="PROVED", parts=parts)
    forged = rehash(forged.model_copy(update={"verdict": "PROVED"}))
    result = certify(forged, broken)
    assert not result.ok
    assert any(a.obligation.property_id == pid for a in result.failed), result.untrusted


def test_k_induction_beyond_k1_is_rechecked() -> None:
    from tests.prove.test_prove import TWO_STEP

    spec = load_spec(TWO_STEP)
    cert = Certificate.from_report(prove(spec, SolverOptions(k_max=2, spacer=False)))
    result = certify(cert, spec)
    assert result.ok
    assert "never-a/main/step k=2" in {a.obligation.id for a in result.answers}
    # the same proof at k=1 is not a proof, and cvc5 says so
    prop = next(p for p in cert.properties if p.id == "never-a")
    parts = [h.model_copy(update={"k": 1}) for h in prop.parts]
    bad = certify(with_property(cert, "never-a", parts=parts), spec)
    assert [a.obligation.id for a in bad.failed] == ["never-a/main/step k=1"]


def test_a_certificate_for_another_spec_is_refused(mutate: Any, shipped_cert: Certificate) -> None:
    other = mutate(lambda d: d["constants"]["align_window_x_um"].update(value=7.0))
    with pytest.raises(CertificateError, match="not electrode-implantation-v1"):
        certify(shipped_cert, other)


def test_a_malformed_obligation_is_an_error_not_a_pass() -> None:
    ob = Obligation("p", "main", "step k=0", "unsat", "(set-logic ALL)\n(assert (< |x| 1))\n")
    answer = run_cvc5(ob)
    assert answer.answer.startswith("error") and not answer.ok


def test_cli_certify(spec: Spec, tmp_path: Path, shipped_cert: Certificate) -> None:
    from typer.testing import CliRunner

    from medvla_safety.outputs.cli import app

    runner = CliRunner()
    path = tmp_path / "cert.json"
    shipped_cert.write(path)
    ok = runner.invoke(app, ["certify", str(path), "--smt2", str(tmp_path / "smt2")])
    assert ok.exit_code == 0, ok.output
    assert "obligations re-checked by cvc5, 0 trusted" in ok.stdout
    n = int(ok.stdout.split("/")[0])
    assert len(list((tmp_path / "smt2").glob("*.smt2"))) == n
    forged = with_property(shipped_cert, "estop-latch", parts=[])
    forged.write(path)
    bad = runner.invoke(app, ["certify", str(path)])
    assert bad.exit_code == 1
    assert "1 trusted" in bad.stdout and "TRUSTED (not re-checked) estop-latch" in bad.stderr
    path.write_text(path.read_text().replace('"k": 0', '"k": 1', 1))
    altered = runner.invoke(app, ["certify", str(path)])
    assert altered.exit_code != 0 and "altered" in str(altered.exception)


# ---- the checker's reading of the spec against the compiled gate ----------------------------


def _state_strategy(spec: Spec) -> st.SearchStrategy[dict[str, Any]]:
    fields: dict[str, st.SearchStrategy[Any]] = {}
    for v in spec.gate_variables:
        if v.type.kind is Kind.BOOL:
            fields[v.name] = st.booleans()
        elif v.type.kind is Kind.ENUM:
            fields[v.name] = st.sampled_from(v.type.members)
        elif v.type.kind is Kind.INT:
            assert v.lo is not None and v.hi is not None
            fields[v.name] = st.integers(int(v.lo), int(v.hi))
        else:
            assert v.lo is not None and v.hi is not None
            lo, hi = float(v.lo), float(v.hi)
            # boundary values and their float neighbours, and anything in between
            edges = [
                x
                for b in (
                    Fraction(str(c.value))
                    for c in spec.constants.values()
                    if not isinstance(c.value, bool)
                )
                for x in (float(b),)
                if lo <= x <= hi
            ]
            fields[v.name] = st.one_of(
                st.floats(lo, hi, allow_nan=False), st.sampled_from(edges or [lo])
            )
    return st.fixed_dictionaries(fields)


def _values(w: Writer, spec: Spec, state: dict[str, Any], tag: str) -> list[str]:
    out = []
    for v in spec.gate_variables:
        x = state[v.name]
        text = real_literal(Fraction(x)) if v.type.kind is Kind.REAL else w.literal(x, v.type)
        out.append(f"(= {w.var(tag, v.name)} {text})")
    return out


def _checker_reads(spec: Spec, state: dict[str, Any], query: str) -> str:
    w = Writer(spec)
    sc = Script(w)
    sc.lines += w.declare("s0", with_action=True) + w.declare("m0", with_action=False)
    for c in _values(w, spec, state, "s0"):
        sc.add(c)
    sc.add(query)
    return run_cvc5(Obligation("reading", "-", "-", "sat", sc.text())).answer


@given(data=st.data())
def test_the_checkers_guards_agree_with_the_compiled_gate(spec: Spec, data: Any) -> None:
    state = data.draw(_state_strategy(spec))
    allowed = spec.allowed(state)
    w = Writer(spec)
    name = data.draw(st.sampled_from(spec.function_names))
    answer = _checker_reads(spec, state, w.guard(spec.functions[name], "s0"))
    assert answer == ("sat" if name in allowed else "unsat"), (name, state)


@given(data=st.data())
def test_the_checkers_effects_agree_with_the_gates(spec: Spec, data: Any) -> None:
    state = data.draw(_state_strategy(spec))
    action = data.draw(st.sampled_from([a.label for a in spec.actions]))
    w = Writer(spec)
    after = spec.apply_effects(state, action)
    effects = " ".join(t for _, t in w.effects("s0", "m0"))
    expected = _values(w, spec, {**state, **after}, "m0")
    controlled = [c for c in expected if any(f".{n}|" in c.split()[1] for n in after)]
    query = f"(and {w.taken('s0', action)} {effects} (not (and true {' '.join(controlled)})))"
    assert _checker_reads(spec, state, query) == "unsat", (action, state, after)


def test_a_recovery_proof_of_another_depth_is_not_trusted(
    spec: Spec, shipped_cert: Certificate
) -> None:
    prop = next(p for p in shipped_cert.properties if p.id == "camera-recovers")
    parts = [h.model_copy(update={"depth": 3}) for h in prop.parts]
    result = certify(with_property(shipped_cert, "camera-recovers", parts=parts), spec)
    assert not result.ok
    assert any("camera-recovers/main: depth 3 is not within=1" in u for u in result.untrusted)
