"""The kernel's rooms and their import rules, read from every module's AST.

Importing a module cannot see the imports done inside functions; the AST can. Every module of
``medvla_safety`` is parsed, function bodies included, and each import is checked: ``import``
and ``from ... import`` (relative ones resolved), ``importlib.import_module("...")`` and
``__import__("...")`` with a literal name, and import strings (``"package.module:Name"``).

The rules (docs/architecture.md):

- the kernel imports no ``policy`` and no ``sim``, not even lazily;
- foundations (errors, canonical, artefact, _z3, _moved) import only foundations;
- run time imports only foundations and run time;
- analysis imports foundations, run time and analysis;
- outputs: the evidence readers import no report, assurance case or CLI; the assurance case
  imports no report or CLI; the report no CLI.

One table (:data:`ROOMS`) says which room each unit is in; the test reads the layout in the
tree (the rooms as folders after the relayout, the units side by side before it), so it runs
on both.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

import medvla_safety

PACKAGE = Path(medvla_safety.__file__).resolve().parent
NAME = "medvla_safety"
OUTSIDE = ("medvla_policy", "medvla_sim", "policy", "sim")
"""Top-level packages of this repository that the kernel must never import (and their old names)."""

# unit (dotted, below medvla_safety, as before the relayout) -> (room, its place after it)
ROOMS: dict[str, tuple[str, str]] = {
    "": ("facade", ""),
    "errors": ("foundation", "errors"),
    "canonical": ("foundation", "canonical"),
    "artefact": ("foundation", "artefact"),
    "_z3": ("foundation", "_z3"),
    "_moved": ("foundation", "_moved"),
    **{
        unit: ("runtime", f"runtime.{unit}")
        for unit in (
            "spec",
            "expr",
            "gate",
            "audit",
            "shield",
            "proposer",
            "loop",
            "deadline",
            "trials",
            "integrations",
        )
    },
    **{
        unit: ("analysis", f"analysis.{unit}")
        for unit in (
            "prove",
            "certify",
            "fuzz",
            "mutate",
            "oracle",
            "conform",
            "testing",
            "executor",
            "plugins",
            "plants",
            "problems",
        )
    },
    "report.inputs": ("evidence", "outputs.evidence.inputs"),
    "report.traceability": ("evidence", "outputs.evidence.traceability"),
    "report.provenance": ("evidence", "outputs.evidence.provenance"),
    "report.evidence": ("evidence", "outputs.evidence.readers"),
    "learning": ("evidence", "outputs.evidence.learning"),
    "report": ("report", "outputs.report"),
    "assurance": ("assurance", "outputs.assurance"),
    "cli": ("cli", "outputs.cli"),
    "__main__": ("cli", "__main__"),  # python -m medvla_safety: the CLI
    # the layer packages themselves (after the relayout): their __init__ holds a docstring
    "<runtime>": ("runtime", "runtime"),
    "<analysis>": ("analysis", "analysis"),
    "<outputs>": ("evidence", "outputs"),
    "<evidence>": ("evidence", "outputs.evidence"),
}

_BELOW = ("foundation", "runtime", "analysis", "evidence", "assurance", "report", "cli")
MAY_IMPORT: dict[str, frozenset[str]] = {
    room: frozenset(_BELOW[: i + 1]) for i, room in enumerate(_BELOW)
}
"""What each room may import: the rooms below it, and itself."""
MAY_IMPORT["facade"] = frozenset({"foundation", "runtime"})

RELAID = (PACKAGE / "runtime").is_dir()
"""Whether the tree has the rooms as folders (after the relayout)."""

# (importing unit, imported name): each one a known violation, to be removed; an entry that
# no longer occurs fails the test (remove it), and so does any violation not listed here.
PENDING: dict[tuple[str, str], str] = {
    # empty: the last ones (cli.simulate, cli.demo and plugins importing policy, plugins
    # naming sim's plant) went when the policy commands and the sim plant became entry points
}

# by design, with the reason in docs/architecture.md
DESIGNED: dict[tuple[str, str], str] = {
    # Gate.from_spec(reprove=True) proves the spec at start-up, and a gate checks the proof
    # certificate it is built from: run time reads the prover's certificate, lazily (the gate
    # runs without z3)
    ("gate.build", "prove"): "the gate's reprove=True and its certificate check",
}


def _current(unit: str) -> str:
    """The dotted module name of a table unit in this tree."""
    place = ROOMS[unit][1] if RELAID else unit.strip("<>")
    return f"{NAME}.{place}" if place else NAME


def _prefixes() -> list[tuple[str, str, str]]:
    """(current dotted prefix, table unit, room), longest prefix first."""
    rows = [(_current(u), u, room) for u, (room, _) in ROOMS.items()]
    if not RELAID:
        rows = [r for r in rows if not r[1].startswith("<")]
    return sorted(rows, key=lambda r: -len(r[0]))


PREFIXES = _prefixes()


def classify(module: str) -> tuple[str, str] | None:
    """(table unit, room) of a kernel module, None when no row covers it."""
    for prefix, unit, room in PREFIXES:
        if module == prefix or (prefix != NAME and module.startswith(prefix + ".")):
            return unit, room
    return None


def unit_of(module: str) -> str:
    """The table key of ``module`` itself, below its unit (``gate.gate`` for the gate's module)."""
    found = classify(module)
    assert found is not None
    unit = found[0]
    prefix = _current(unit)
    rest = module[len(prefix) :].lstrip(".")
    return ".".join(p for p in (unit, rest) if p)


def kernel_modules() -> Iterator[tuple[str, Path]]:
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        yield ".".join(parts), path


def _exists(module: str) -> bool:
    base = PACKAGE.parent.joinpath(*module.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _import_string(value: str) -> str | None:
    """The module of ``package.module:Name`` (or ``package.module``) for this repo's packages."""
    head = value.partition(":")[0]
    if not head or head.split(".")[0] not in (NAME, *OUTSIDE):
        return None
    if not all(p.isidentifier() for p in head.split(".")):
        return None
    if ":" not in value and "." not in head and head in OUTSIDE:
        return None  # a bare word "policy" or "sim" in a message is no import
    return head


def imports_of(module: str, path: Path) -> Iterator[tuple[int, str]]:
    """(line, imported module) for every import in ``path``'s AST, function bodies included."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            yield node.lineno, mod
            for alias in node.names:
                if _exists(f"{mod}.{alias.name}"):
                    yield node.lineno, f"{mod}.{alias.name}"
        elif isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if called in ("import_module", "__import__") and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    yield node.lineno, arg.value
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            target = _import_string(node.value)
            if target is not None and ":" in node.value:
                yield node.lineno, target


def violations() -> dict[tuple[str, str], list[str]]:
    """(importing unit, imported unit or outside package) -> where, for every broken rule."""
    found: dict[tuple[str, str], list[str]] = {}
    for module, path in kernel_modules():
        src = classify(module)
        assert src is not None, f"{module} is in no room: add its unit to ROOMS in {__file__}"
        src_room = src[1]
        for line, target in imports_of(module, path):
            top = target.split(".")[0]
            where = f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
            if top in OUTSIDE:
                found.setdefault((unit_of(module), top), []).append(where)
                continue
            if top != NAME or target == NAME:
                continue  # the package itself (__version__, __file__, the facade) is everyone's
            dst = classify(target)
            if dst is None:
                continue  # a name that is no module of the kernel (an attribute, a typo)
            dst_unit, dst_room = dst
            if dst_room not in MAY_IMPORT[src_room]:
                key = (unit_of(module), dst_unit)
                found.setdefault(key, []).append(f"{where} ({src_room} -> {dst_room})")
    return found


def _known(key: tuple[str, str], table: dict[tuple[str, str], str]) -> str | None:
    """The table entry covering ``key`` (its importing unit, or a unit above it)."""
    src, dst = key
    parts = src.split(".")
    for n in range(len(parts), 0, -1):
        hit = table.get((".".join(parts[:n]), dst))
        if hit is not None:
            return hit
    return None


FOUND = violations()


def test_every_kernel_module_is_in_a_room() -> None:
    modules = [m for m, _ in kernel_modules()]
    assert len(modules) > 100
    assert all(classify(m) is not None for m in modules)
    assert classify(_current("gate") + ".gate") == ("gate", "runtime")


def test_the_kernel_imports_no_policy_and_no_sim() -> None:
    new = {k: v for k, v in FOUND.items() if k[1] in OUTSIDE and _known(k, PENDING) is None}
    assert not new, "the kernel imports the policy side or the simulator:\n" + "\n".join(
        w for ws in new.values() for w in ws
    )


def test_each_layer_imports_only_the_layers_below_it() -> None:
    new = {
        k: v
        for k, v in FOUND.items()
        if k[1] not in OUTSIDE and _known(k, PENDING) is None and _known(k, DESIGNED) is None
    }
    assert not new, "imports that break the layer rules:\n" + "\n".join(
        w for ws in new.values() for w in ws
    )


def test_the_pending_list_holds_only_what_still_happens() -> None:
    stale = [k for k in PENDING if not any(_known(f, {k: "x"}) for f in FOUND)]
    assert not stale, f"remove from PENDING (fixed): {stale}"
    stale = [k for k in DESIGNED if not any(_known(f, {k: "x"}) for f in FOUND)]
    assert not stale, f"remove from DESIGNED (no longer imported): {stale}"


SAMPLE = """
import medvla_safety.runtime.gate
def later():
    from medvla_policy.registry import create
    import importlib
    importlib.import_module("medvla_sim.plant")
    return "medvla_policy.scripted:ScriptedExpert", "the policy decides"
"""


def test_the_reader_sees_imports_inside_functions(tmp_path: Path) -> None:
    f = tmp_path / "mod.py"
    f.write_text(SAMPLE, encoding="utf-8")
    seen = [m for _, m in imports_of("medvla_safety.x", f)]
    assert seen == [
        "medvla_safety.runtime.gate",
        "medvla_policy.registry",
        "importlib",
        "medvla_sim.plant",
        "medvla_policy.scripted",
    ]


@pytest.mark.parametrize(
    ("src", "dst", "allowed"),
    [
        ("gate", "spec", True),
        ("gate", "report", False),
        ("prove", "cli", False),
        ("report.evidence", "assurance", False),
        ("assurance", "report.inputs", True),
        ("assurance", "report", False),
        ("report", "assurance", True),
        ("errors", "spec", False),
    ],
)
def test_the_rules_table(src: str, dst: str, allowed: bool) -> None:
    assert (ROOMS[dst][0] in MAY_IMPORT[ROOMS[src][0]]) is allowed


# -- the policy side: the proposers and the model internals use no learning workflow ---------

POLICY = PACKAGE.parent / "policy" / "medvla_policy"
WORKFLOWS = ("data", "train", "e2e", "evaluate", "reproduce", "learned_demo", "cli")
"""The policy side's workflows (data generation, training, the end-to-end baselines, the
evaluation and the paper's reproduction, the commands); the rest of ``policy`` (the proposers,
the prompt, ``policy/medvla_policy/model``) is what a proposer needs at run time."""

# (module below policy, without a leading "model.", workflow) -> why it is still there
POLICY_PENDING: dict[tuple[str, str], str] = {
    # empty: the model manifest is read by medvla_policy.model.model_folder (the proposer's
    # room), written by medvla_policy.train.manifest
}


def _policy_key(path: Path) -> str:
    parts = list(path.relative_to(POLICY).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    if parts[:1] == ["model"]:
        parts = parts[1:]
    return ".".join(parts)


def policy_violations() -> dict[tuple[str, str], list[str]]:
    found: dict[tuple[str, str], list[str]] = {}
    for path in sorted(POLICY.rglob("*.py")):
        key = _policy_key(path)
        if not key or key.split(".")[0] in WORKFLOWS:
            continue
        module = ".".join(path.relative_to(POLICY.parent).with_suffix("").parts)
        for line, target in imports_of(module.removesuffix(".__init__"), path):
            parts = target.split(".")
            if parts[0] == "medvla_policy" and len(parts) > 1 and parts[1] in WORKFLOWS:
                where = f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
                found.setdefault((key, parts[1]), []).append(where)
    return found


def test_the_proposers_and_model_internals_use_no_learning_workflow() -> None:
    found = policy_violations()
    new = {k: v for k, v in found.items() if k not in POLICY_PENDING}
    assert not new, "the proposer side imports a workflow of the policy side:\n" + "\n".join(
        w for ws in new.values() for w in ws
    )
    stale = [k for k in POLICY_PENDING if k not in found]
    assert not stale, f"remove from POLICY_PENDING (fixed): {stale}"
