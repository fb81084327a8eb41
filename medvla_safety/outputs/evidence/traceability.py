"""The traceability matrix: hazard → requirement → property → evidence.

The evidence of a property is its proof verdict, the tests that mention its id, the fuzz
coverage of the guard conditions it concerns, and the spec mutants it kills.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import medvla_safety
from medvla_safety.runtime.expr.nodes import Enabled, walk
from medvla_safety.runtime.expr.reference import reads
from medvla_safety.runtime.spec.compiled import Property, Spec

__all__ = [
    "default_tests_dir",
    "evidence_tests_dir",
    "find_tests",
    "is_shipped",
    "project_path",
    "pytest_selection",
    "related_atoms",
    "traceability",
]

_PROJECT = Path(medvla_safety.__file__).resolve().parent.parent


def default_tests_dir() -> Path | None:
    """The ``tests/`` folder next to the package, in a source checkout."""
    candidate = _PROJECT / "tests"
    return candidate if candidate.is_dir() else None


def is_shipped(spec: Spec) -> bool:
    """True when ``spec`` is one this project ships: the same id and text as its ``specs/``.

    Only a shipped spec's properties are named by the library's own tests; a copy whose text
    differs (a user's edit) is the user's spec.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> is_shipped(load_spec("electrode-implantation-v1"))
        True
    """
    from medvla_safety.errors import SpecError
    from medvla_safety.runtime.spec import load_spec

    for folder in (_PROJECT / "medvla_safety" / "_specs", _PROJECT / "specs"):
        for path in sorted(folder.glob("*.yaml")) if folder.is_dir() else ():
            try:
                if f"id: {spec.id}" not in path.read_text(encoding="utf-8"):
                    continue
                if load_spec(path).sha256 == spec.sha256:
                    return True
            except (OSError, UnicodeDecodeError, SpecError):
                continue
    return False


def evidence_tests_dir(spec: Spec | None, tests_dir: Path | None) -> Path | None:
    """The tests folder searched for evidence about ``spec``'s properties.

    The folder given (``--tests DIR``); else, for a spec this project ships, the checkout's
    ``tests/``; else none: the library's own tests are no evidence for a user's properties,
    and a report says the user's tests were not searched.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> evidence_tests_dir(load_spec("electrode-implantation-v1"), None).name
        'tests'
    """
    if tests_dir is not None:
        return tests_dir
    if spec is not None and is_shipped(spec):
        return default_tests_dir()
    return None


def project_path(path: str | Path, project: Path | None = None) -> str:
    """A path as a report prints it: never an absolute path of the machine it ran on.

    Relative to the project (the checkout the package lives in), else to the working folder;
    a path outside both is named by its last part only.

    Example:
        >>> project_path(Path(medvla_safety.__file__).resolve().parent / "errors.py")
        'medvla_safety/errors.py'
        >>> project_path("/somewhere/else/evidence")
        'evidence (outside the project)'
    """
    p = Path(path).resolve()
    for base in (project or _PROJECT, Path.cwd().resolve()):
        if p.is_relative_to(base):
            return p.relative_to(base).as_posix() or "."
    return f"{p.name} (outside the project)"


def _pattern(ident: str) -> re.Pattern[str]:
    # a property id is a word of letters, digits and dashes: "estop-latch" is not "estop-latches"
    return re.compile(rf"(?<![\w-]){re.escape(ident)}(?![\w-])")


def find_tests(
    tests_dir: Path, ids: Iterable[str], exclude: Iterable[str] = ("report", "assurance")
) -> dict[str, list[str]]:
    """The tests that mention each id: ``{id: ["tests/x/test_y.py::test_z", ...]}``.

    A test mentions an id when the id appears in its source (decorators included). A mention
    outside every test function is listed as the file with ``(module level)``.

    Args:
        tests_dir: The tests folder.
        ids: The ids to look for.
        exclude: Sub-folders of ``tests_dir`` not searched (the report's and the assurance
            case's own tests, which name every property to test the matrix itself).
    """
    patterns = {i: _pattern(i) for i in ids}
    found: dict[str, list[str]] = {i: [] for i in patterns}
    skip = set(exclude)
    base = tests_dir.parent
    for path in sorted(tests_dir.rglob("*.py")):
        rel_parts = path.relative_to(tests_dir).parts
        if rel_parts and rel_parts[0] in skip:
            continue
        try:
            source = path.read_text(encoding="utf-8")
            tree = ast.parse(source)
        except (OSError, UnicodeDecodeError, SyntaxError):
            continue
        if not any(p.search(source) for p in patterns.values()):
            continue
        lines = source.splitlines()
        rel = path.relative_to(base).as_posix()
        covered: set[str] = set()
        for node, owner in _test_functions(tree):
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            body = "\n".join(lines[first - 1 : node.end_lineno])
            name = f"{rel}::{owner + '::' if owner else ''}{node.name}"
            for ident, pat in patterns.items():
                if pat.search(body):
                    found[ident].append(name)
                    covered.add(ident)
        for ident, pat in patterns.items():
            if ident not in covered and pat.search(source):
                found[ident].append(f"{rel} (module level)")
    return found


def pytest_selection(found: Mapping[str, Iterable[str]]) -> list[str]:
    """The pytest arguments that run exactly the tests :func:`find_tests` found.

    A test is its node id (``tests/x/test_y.py::TestC::test_z``, every parameter); a mention
    at module level is the whole file (the assurance case counts every test in it). A node
    id inside a file that runs whole is left out, so nothing runs twice.

    Example:
        >>> pytest_selection({"p": ["tests/a.py::test_x", "tests/b.py (module level)"],
        ...                   "q": ["tests/b.py::test_y", "tests/a.py::test_x"]})
        ['tests/a.py::test_x', 'tests/b.py']
    """
    tests = {t for names in found.values() for t in names}
    whole = {t.removesuffix(" (module level)") for t in tests if t.endswith(" (module level)")}
    nodes = {t for t in tests if not t.endswith(" (module level)")}
    return sorted(whole | {t for t in nodes if t.split("::", 1)[0] not in whole})


def _test_functions(
    tree: ast.Module,
) -> list[tuple[ast.FunctionDef | ast.AsyncFunctionDef, str]]:
    out: list[tuple[ast.FunctionDef | ast.AsyncFunctionDef, str]] = []
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith(
            "test"
        ):
            out.append((node, ""))
        elif isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
            for item in node.body:
                if isinstance(
                    item, ast.FunctionDef | ast.AsyncFunctionDef
                ) and item.name.startswith("test"):
                    out.append((item, node.name))
    return out


def _concerns(prop: Property, spec: Spec) -> tuple[set[str], set[str]]:
    """The functions and state variables a property is about."""
    if prop.kind in ("action", "always_enabled", "step", "recovery") and prop.function:
        return ({prop.function} & set(spec.functions)), set()
    if prop.kind == "latch":
        return set(spec.functions), {prop.flag} if prop.flag else set()
    if prop.kind == "live":
        return set(prop.functions or spec.functions), set()
    functions: set[str] = set()
    variables: set[str] = set()
    for expr in (prop.condition, prop.measure):
        if expr is None:
            continue
        functions |= {n.function for n in walk(expr) if isinstance(n, Enabled)}
        if not functions:
            variables |= set(reads(expr))
    return functions, variables


def related_atoms(prop: Property, spec: Spec) -> list[str]:
    """The guard conditions (fuzz coverage atoms) a property concerns, in declaration order."""
    from medvla_safety.analysis.fuzz.atoms import guard_atoms

    functions, variables = _concerns(prop, spec)
    out = []
    for atom in guard_atoms(spec):
        sites = {s.split(".", 1)[0] for s in atom.sites}
        if sites & functions or atom.variables & variables:
            out.append(atom.text)
    return out


def traceability(
    spec: Spec | None,
    proof: Mapping[str, Any] | None,
    certificate: Mapping[str, Any] | None,
    mutation: Mapping[str, Any] | None,
    fuzz: Mapping[str, Any] | None,
    tests_dir: Path | None,
) -> dict[str, Any]:
    """The matrix rows for every hazard, and the properties traced to none."""
    if spec is None:
        return {"status": "missing", "reason": "the spec could not be loaded"}
    verdicts: dict[str, str] = {}
    if certificate is not None:
        verdicts.update(
            {p.get("id", ""): p.get("verdict", "") for p in certificate.get("properties") or []}
        )
    if proof is not None:
        verdicts.update({r.get("id", ""): r.get("verdict", "") for r in proof.get("results") or []})
    ids = [p.id for p in spec.properties]
    tests = find_tests(tests_dir, ids) if tests_dir is not None else None
    seen: dict[str, tuple[bool, bool]] = {}
    if fuzz is not None:
        for a in (fuzz.get("coverage") or {}).get("atoms") or []:
            seen[a.get("condition", "")] = (bool(a.get("seen_true")), bool(a.get("seen_false")))
    kills: dict[str, int] = {i: 0 for i in ids}
    sole: dict[str, int] = {i: 0 for i in ids}
    # a run that stopped at each mutant's first refutation names one killer: kills per
    # property are then not counted (None), never shown as none
    counted = mutation is not None and mutation.get("killers") != "first"
    if mutation is not None:
        for r in mutation.get("results") or []:
            killers = [k for k in r.get("killed_by") or [] if k in kills]
            for k in killers:
                kills[k] += 1
            if len(killers) == 1:
                sole[killers[0]] += 1
    evidence: dict[str, dict[str, Any]] = {}
    for prop in spec.properties:
        atoms = related_atoms(prop, spec)
        both = [a for a in atoms if seen.get(a) == (True, True)]
        evidence[prop.id] = {
            "id": prop.id,
            "kind": prop.kind,
            "requirement": (prop.requirement or prop.description or "").strip(),
            "verdict": verdicts.get(prop.id, "not run"),
            "tests": None if tests is None else tests.get(prop.id, []),
            "atoms": len(atoms),
            "atoms_covered": None if fuzz is None else len(both),
            "uncovered": [] if fuzz is None else [a for a in atoms if a not in both],
            "kills": kills[prop.id] if counted else None,
            "sole_kills": sole[prop.id] if counted else None,
        }
    hazards = []
    for hid, text in spec.hazards.items():
        props = [evidence[p.id] for p in spec.properties if hid in p.hazards]
        hazards.append({"id": hid, "text": text, "properties": props})
    untraced = [evidence[p.id] for p in spec.properties if not p.hazards]
    return {
        "status": "ok",
        "hazards": hazards,
        "untraced": untraced,
        "unaddressed": [h["id"] for h in hazards if not h["properties"]],
        "tests_dir": project_path(tests_dir) if tests_dir is not None else None,
        "tests": tests,
        "proof_run": proof is not None or certificate is not None,
        "fuzz_run": fuzz is not None,
        "mutation_run": mutation is not None,
    }
