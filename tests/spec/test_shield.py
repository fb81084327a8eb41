"""The spec's ``shield`` section: compiled into ``spec.shield``, every mistake a located error."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.errors import SpecError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import load_spec, load_spec_text
from medvla_safety.runtime.spec.shield import HeightTest
from tests.conftest import SPEC_PATH

TEXT = SPEC_PATH.read_text()


def edited(*pairs: tuple[str, str]) -> str:
    text = TEXT
    for old, new in pairs:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


def line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def issues(text: str) -> list:
    with pytest.raises(SpecError) as info:
        load_spec_text(text, "bad.yaml")
    return list(info.value.issues)


def test_the_shipped_spec_compiles_its_shield() -> None:
    shield = load_spec("electrode-implantation-v1").shield
    assert shield is not None
    assert shield.command == (
        "dx_um", "dy_um", "dz_um", "d_led", "d_focus_um", "restart_camera", "home",
    )  # fmt: skip
    assert shield.events == ("restart_camera", "home") and shield.event_threshold == 0.5
    assert dict(shield.deadband) == {
        "dx_um": 0.5, "dy_um": 0.5, "dz_um": 0.5, "d_led": 0.005, "d_focus_um": 1.0,
    }  # fmt: skip
    first = shield.rules[0]
    assert first.function == "INSERT" and first.exclusive and not first.continues
    assert first.tip_before == HeightTest("alignment_um", below=False)
    assert first.tip_after == HeightTest("alignment_um", below=True)
    assert shield.rules[2].function is None and shield.rules[2].reason


def test_the_shield_is_part_of_the_specs_hash() -> None:
    base = load_spec_text(TEXT)
    # fuzz cases and mutants carry the document without its nulls: the same spec, the same hash
    again = load_spec(base.model.model_dump(mode="json", exclude_none=True))
    assert again.sha256 == base.sha256 and again.shield == base.shield
    moved = load_spec_text(edited(("alignment_um: 400.0", "alignment_um: 401.0")))
    assert moved.shield is not None and moved.shield.heights["alignment_um"] == 401.0
    assert moved.sha256 != base.sha256
    # a spec without a shield section has none, and hashes as it did before the section existed
    start, end = TEXT.index("\nshield:"), TEXT.index("\ninit:")
    bare = load_spec_text(TEXT[:start] + TEXT[end:])
    assert bare.shield is None and "shield" not in bare.model.model_dump(exclude_none=True)


def test_a_malformed_shield_is_a_located_spec_error_with_every_problem_at_once() -> None:
    text = edited(
        ("- function: ADJUST_FOCUS", "- function: ADJUST_FOKUS"),
        ("components: [d_focus_um]", "components: [d_fokus_um]"),
        ("    dy_um: 0.5\n", "    dy_um: -0.5\n"),
        ("event_threshold: 0.5", "event_threshold: 1.5"),
        ("tip_after: {below: alignment_um}", "tip_after: {below: alignment_zone}"),
    )
    found = issues(text)
    by_message = {i.message: i for i in found}
    assert len(found) == 5, [str(i) for i in found]
    fn = by_message["unknown function 'ADJUST_FOKUS'"]
    assert fn.file == "bad.yaml" and fn.line == line_of(text, "ADJUST_FOKUS")
    assert fn.hint == "did you mean 'ADJUST_FOCUS'?"
    comp = by_message["unknown command component 'd_fokus_um'"]
    assert comp.line == line_of(text, "[d_fokus_um]") and comp.hint == "did you mean 'd_focus_um'?"
    band = next(i for i in found if "-0.5" in i.message)
    assert "threshold" in band.message and band.line == line_of(text, "dy_um: -0.5")
    assert band.path == "shield.deadband.dy_um"
    event = next(i for i in found if "1.5" in i.message)
    assert "[0, 1)" in event.message and event.line == line_of(text, "event_threshold: 1.5")
    height = by_message["unknown height 'alignment_zone'"]
    assert height.hint == "did you mean 'alignment_um'?"
    assert height.path == "shield.rules[0].tip_after.below"


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("vertical: dz_um", "vertical: dw_um", "unknown command component 'dw_um'"),
        ("events: [restart_camera, home]", "events: [restart_camera, homing]", "'homing'"),
        ("    d_led: 0.005\n", "    d_led: 0.005\n    home: 0.1\n", "'home' is an event"),
        ("    dx_um: 0.5 ", "    dx_um: half_um ", "half_um"),
        ("    plane_um: 0.0 ", "    plane: 0.0 ", "must name plane_um"),
        ("tip_after: {below: alignment_um}", "tip_after: {}", "exactly one of"),
        ("function: null\n", "function: null\n      continues: true\n", "must name it"),
        (
            "components: [dz_um]\n      dz: down\n      tip_before: {at_or_above",
            "components: [dx_um]\n      dz: down\n      tip_before: {at_or_above",
            "must claim it",
        ),
        ("event_threshold: 0.5", "event_threshold: yes", "(got True)"),
        ("event_threshold: 0.5", "event_threshold: exposure_lo", ""),  # a constant is fine
    ],
)
def test_each_kind_of_shield_mistake_is_named(old: str, new: str, message: str) -> None:
    text = edited((old, new))
    if not message:
        assert load_spec_text(text).shield is not None
        return
    found = issues(text)
    assert any(message in str(i) for i in found), [str(i) for i in found]
    assert all(i.line is not None for i in found)
    assert any((i.path or "").startswith("shield") for i in found)


def test_the_cli_refuses_a_spec_with_a_malformed_shield(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(edited(("- function: RESTART_CAMERA", "- function: RESTART_CAM")))
    r = CliRunner().invoke(app, ["show", str(bad)])
    assert r.exit_code == 3
    line = line_of(bad.read_text(), "function: RESTART_CAM\n")
    assert f"{bad}:{line}:" in r.output.replace("\n", "")
    assert "RESTART_CAMERA" in r.output  # the did-you-mean hint


# ---- the continuation of an allowed function: judged each command, proved (issue 10) -------

CONTINUES = "      requires: vision_ready and range_initialized and not estop_latched\n"


def test_the_continues_rule_is_judged_within_the_window_and_its_condition_is_proved() -> None:
    from medvla_safety.analysis.prove import prove
    from medvla_safety.analysis.prove.results import Verdict

    spec = load_spec("electrode-implantation-v1")
    assert spec.shield is not None
    (rule,) = [r for r in spec.shield.rules if r.continues]
    assert rule.function == "INSERT" and rule.requires is not None
    assert rule.requires_text == "vision_ready and range_initialized and not estop_latched"
    assert spec.timing is not None and rule.window_s == float(spec.timing.duration_s["INSERT"])
    # the compiler derives the invariant that carries insert-only-when-truly-aligned's
    # gate-visible conjuncts; the prover proves it like any property
    (derived,) = [p for p in spec.properties if p.id == "shield-continues-INSERT"]
    # (H4 from insert-only-unlatched: a continuation after the E-stop is latched)
    assert derived.kind == "invariant" and set(derived.hazards) == {"H1", "H2", "H3", "H4"}
    always = derived.texts["always"]
    assert always.startswith("(vision_ready and range_initialized and not estop_latched)")
    assert "camera_ok" in always and "true_err" not in always  # hidden ones: the window's
    report = prove(spec, only={"shield-continues-INSERT"})
    (result,) = [r for r in report.results if r.id == "shield-continues-INSERT"]
    assert result.verdict is Verdict.PROVED


def test_a_continuation_condition_that_does_not_carry_the_property_is_refuted() -> None:
    from medvla_safety.analysis.prove import prove
    from medvla_safety.analysis.prove.results import Verdict

    # without range_initialized a continuation could run on a lost range: REFUTED
    weak = load_spec_text(
        edited((CONTINUES, "      requires: vision_ready and not estop_latched\n"))
    )
    report = prove(weak, only={"shield-continues-INSERT"})
    (result,) = [r for r in report.results if r.id == "shield-continues-INSERT"]
    assert result.verdict is Verdict.REFUTED


def test_the_cli_refutes_a_weak_continuation_condition(tmp_path: Path) -> None:
    bad = tmp_path / "weak.yaml"
    bad.write_text(edited((CONTINUES, "      requires: range_initialized\n")))
    r = CliRunner().invoke(app, ["prove", str(bad), "-p", "shield-continues-INSERT"])
    assert r.exit_code != 0
    assert "shield-continues-INSERT" in r.output.replace("\n", "") or "REFUTED" in r.output
    assert "REFUTED" in r.output


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (CONTINUES, "", "must say what each continuing command is judged by"),
        (CONTINUES, "      requires: abs(true_err_x_um) <= 1\n", "true_err_x_um"),
        (
            "      exclusive: true\n      continues: true\n",
            "      exclusive: true\n",
            "only a rule that continues a function has 'requires'",
        ),
        ("    INSERT: 1.25 ", "    ALIGN_NEEDLE: 1.25 ", "time.duration_s.INSERT"),
        (
            "      abs(true_err_x_um) <= (hole_width_x_um - tip_diameter_um) / 2\n",
            "      (abs(true_err_x_um) <= (hole_width_x_um - tip_diameter_um) / 2"
            " or not camera_ok)\n",
            "reads hidden and gate-visible variables",
        ),
    ],
)
def test_each_kind_of_continuation_mistake_is_named(old: str, new: str, message: str) -> None:
    found = issues(edited((old, new)))
    assert any(message in str(i) for i in found), [str(i) for i in found]
    assert all(i.line is not None for i in found)


def test_a_continuation_needs_its_functions_hidden_conjuncts_proved_over_the_window() -> None:
    text = edited(("    during_execution: true\n", ""))
    found = issues(text)
    assert any("is not during_execution" in str(i) for i in found), [str(i) for i in found]


ORDER = "  order: [restart_camera, home, d_led, d_focus_um, dx_um, dy_um, dz_um]\n"


def test_the_plants_execution_order_is_declared_and_each_mistake_in_it_is_located() -> None:
    shield = load_spec("electrode-implantation-v1").shield
    assert shield is not None and shield.execution_order == (
        "restart_camera", "home", "d_led", "d_focus_um", "dx_um", "dy_um", "dz_um",
    )  # fmt: skip
    # without it, the command's own order
    bare = load_spec_text(edited((ORDER, ""))).shield
    assert bare is not None and bare.execution_order == bare.command
    full = "restart_camera, home, d_led, d_focus_um, dx_um, dy_um"
    for new, message in (
        (f"  order: [{full}]\n", "leaves out ['dz_um']"),
        (f"  order: [{full}, dz_um, home]\n", "ordered twice"),
        (
            f"  order: [{full.replace('home', 'homing')}, dz_um]\n",
            "unknown command component 'homing'",
        ),
    ):
        text = edited((ORDER, new))
        (issue,) = [i for i in issues(text) if message in i.message]
        assert issue.line == line_of(text, "  order:"), issue


# ---- coverage: every function a command can issue, every continuation a start (issue 21) -----

RULES = TEXT[
    TEXT.index("  rules:\n", TEXT.index("\nshield:")) : TEXT.index("\n  # What the mapping must")
]


def without_rule(function: str, *, continues: bool = False) -> str:
    """The shipped spec with the (starting or continuing) shield rule of ``function`` removed."""
    blocks = RULES.split("\n    - ")
    keep = [
        b
        for b in blocks
        if not (b.startswith(f"function: {function}") and ("continues: true" in b) == continues)
    ]
    assert len(keep) == len(blocks) - 1, function
    return TEXT.replace(RULES, "\n    - ".join(keep))


@pytest.mark.parametrize(
    "function",
    ["ALIGN_NEEDLE", "ADJUST_EXPOSURE", "ADJUST_FOCUS", "RESTART_CAMERA", "REINITIALIZE_RANGE"],
)
def test_a_function_no_shield_rule_starts_is_a_located_error(function: str) -> None:
    """A command can reach the gate only as a function a rule maps it to: a function no rule
    starts can never be issued under the shield, and the properties that need it (recovery,
    availability) would not hold for the shielded policy."""
    found = issues(without_rule(function))
    (issue,) = found
    assert f"no shield rule starts {function}:" in issue.message
    assert issue.path == "shield.rules" and issue.line is not None
    assert "task.halt" in (issue.hint or "")


def test_the_halt_function_needs_no_shield_rule() -> None:
    """E_STOP is the halt protocol's, issued by no command: the shipped shield has no rule for
    it and loads; a spec halting with another function must map E_STOP to a command."""
    spec = load_spec_text(TEXT)
    assert spec.shield is not None and "E_STOP" not in {r.function for r in spec.shield.rules}
    other = edited(("  halt: E_STOP ", "  halt: REINITIALIZE_RANGE "))
    messages = [i.message for i in issues(other)]
    assert any("no shield rule starts E_STOP:" in m for m in messages), messages


def test_a_continuation_without_a_rule_that_starts_its_function_is_an_error() -> None:
    found = issues(without_rule("INSERT"))
    by_path = {i.path: i for i in found}
    cont = by_path["shield.rules[0].continues"]  # the continues rule is now the first
    assert "continues INSERT, but no rule starts it" in cont.message
    assert cont.line is not None
    assert "no shield rule starts INSERT:" in by_path["shield.rules"].message


# ---- requirements: what the mapping must make of named commands, checked at load -------------


def test_the_shipped_shield_meets_its_requirements() -> None:
    spec = load_spec_text(TEXT)
    assert spec.shield is not None
    ids = [r.id for r in spec.model.shield.requirements] if spec.model.shield else []
    assert ids == [
        "align-at-hover",
        "insert-judged-while-sighted",
        "insertion-continues",
        "no-lateral-move-out-of-sight",
    ]
    # what the compiler checked is what the shielded runner calls
    (cont,) = spec.shield.classify({"dz_um": -50.0}, 290.0, "INSERT")
    assert (cont.function, cont.continued) == ("INSERT", True)
    (refused,) = spec.shield.classify({"dx_um": 5.0}, 290.0, "INSERT")
    assert refused.function is None and "below the alignment zone" in refused.reason


@pytest.mark.parametrize(
    ("old", "new", "broken"),
    [
        # the alignment zone above the hover height: nothing aligns, no insertion starts
        ("alignment_um: 400.0", "alignment_um: 800.0", {0, 1}),
        # the zone below the plant's sight: an insertion starts out of sight, moves there align
        ("alignment_um: 400.0", "alignment_um: 200.0", {1, 2, 3}),
        # the refusal below the zone dropped: a lateral move in the film is ALIGN_NEEDLE
        (
            "    - function: null\n      components: [dx_um, dy_um, dz_um]\n"
            "      tip_before: {below: alignment_um}\n"
            "      reason: below the alignment zone only the straight descent of an allowed "
            "insertion may move\n",
            "",
            {3},
        ),
    ],
)
def test_a_shield_that_breaks_a_requirement_is_a_located_error(
    old: str, new: str, broken: set[int]
) -> None:
    text = edited((old, new))
    found = issues(text)
    paths = {i.path for i in found}
    assert paths == {f"shield.requirements[{k}]" for k in broken}, [str(i) for i in found]
    assert all("is broken: the rules make" in i.message and i.line is not None for i in found)
    assert all((i.hint or "").startswith("the rules decided:") for i in found)


def test_a_dropped_continuation_breaks_the_insertion_requirement() -> None:
    (issue,) = issues(without_rule("INSERT", continues=True))
    assert issue.path == "shield.requirements[2]"
    assert "'insertion-continues' is broken: the rules make refused" in issue.message
    assert "with INSERT in progress" in issue.message


REQ = "      command: {dx_um: 5.0}\n      expect: [ALIGN_NEEDLE]\n"


@pytest.mark.parametrize(
    ("old", "new", "message", "path"),
    [
        (REQ, "      command: {dw_um: 5.0}\n      expect: [ALIGN_NEEDLE]\n", "'dw_um'",
         "shield.requirements[0].command.dw_um"),
        (REQ, "      command: {dx_um: 5.0}\n      expect: [ALIGN_NEEDEL]\n", "'ALIGN_NEEDEL'",
         "shield.requirements[0].expect[0]"),
        ("      hazards: [H5]\n      tip_um: 450.0\n      command: {dx_um",
         "      hazards: [H9]\n      tip_um: 450.0\n      command: {dx_um", "unknown hazard 'H9'",
         "shield.requirements[0].hazards"),
        ("    - id: insertion-continues\n", "    - id: align-at-hover\n", "used twice",
         "shield.requirements[2].id"),
        ("      in_progress: INSERT\n      expect: [INSERT]\n",
         "      in_progress: INSRT\n      expect: [INSERT]\n", "'INSRT'",
         "shield.requirements[2].in_progress"),
    ],
)  # fmt: skip
def test_each_kind_of_requirement_mistake_is_located(
    old: str, new: str, message: str, path: str
) -> None:
    found = issues(edited((old, new)))
    assert any(message in i.message and i.path == path for i in found), [
        (str(i), i.path) for i in found
    ]
    assert all(i.line is not None for i in found)


def test_a_command_under_the_deadbands_amounts_to_nothing() -> None:
    text = edited((REQ, "      command: {dx_um: 0.4}\n      expect: nothing\n"))
    assert load_spec_text(text).shield is not None
    (issue,) = issues(edited((REQ, "      command: {dx_um: 0.4}\n      expect: refused\n")))
    assert "the rules make nothing of" in issue.message
