"""Where the evidence came from: code version, solver, platform and third-party software.

The code version is the git commit of the checkout (with a dirty flag) when the package runs
from one, and always a sha256 over the package's ``.py`` files, which identifies the code of
an installed wheel as well.
"""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import platform
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "CodeVersion",
    "Distribution",
    "code_version",
    "distribution_version",
    "package_sha256",
    "platform_summary",
    "third_party",
]

PROJECT = "medvla-safety"
_NAME = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)")
_EXTRA = re.compile(r"""extra\s*==\s*["']([^"']+)["']""")


@dataclass(frozen=True)
class CodeVersion:
    """The version of the code that builds the report.

    Attributes:
        package_sha256: sha256 over the package's ``.py`` files (relative path and content).
        package_files: How many files that hash covers.
        git_commit: The checkout's commit, when the package runs from a git checkout.
        git_dirty: True when the package's code is not exactly the commit's: a tracked file
            differs, or the package holds files git does not track.
        git_untracked: How many paths of the checkout git does not track.
        git_changed: The tracked files that differ (at most 20 are listed).
        package_untracked: Untracked paths inside the package (at most 20 are listed).
    """

    package_sha256: str
    package_files: int
    git_commit: str | None = None
    git_dirty: bool | None = None
    git_untracked: int = 0
    git_changed: tuple[str, ...] = ()
    package_untracked: tuple[str, ...] = ()


@dataclass(frozen=True)
class Distribution:
    """One installed third-party distribution the project depends on.

    Attributes:
        name: The distribution name.
        version: Its installed version.
        licence: Its licence as its metadata states it (expression, field or classifier).
        via: What brings it in: ``core``, an extra (``report``) or another distribution.
        summary: Its one-line summary.
    """

    name: str
    version: str
    licence: str
    via: str
    summary: str = ""


def package_sha256(package_dir: Path) -> tuple[str, int]:
    """A sha256 over every ``.py`` file under ``package_dir`` and how many there are.

    Each file contributes its path relative to ``package_dir`` and the sha256 of its bytes,
    in sorted order, so the hash is the same on every machine for the same code.
    """
    digest = hashlib.sha256()
    files = sorted(
        p
        for p in package_dir.rglob("*.py")
        if "__pycache__" not in p.relative_to(package_dir).parts
    )
    for path in files:
        rel = path.relative_to(package_dir).as_posix()
        digest.update(rel.encode("utf-8") + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).hexdigest().encode("ascii") + b"\n")
    return digest.hexdigest(), len(files)


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            timeout=20,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


def code_version(package_dir: Path | None = None) -> CodeVersion:
    """The code version of the package at ``package_dir`` (default: this package).

    The git fields are filled only when ``package_dir``'s parent is the top of a git checkout
    (an installed package inside someone else's repository is not attributed to it).
    """
    if package_dir is None:
        import medvla_safety

        package_dir = Path(medvla_safety.__file__).resolve().parent
    sha, count = package_sha256(package_dir)
    root = package_dir.parent
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is None or Path(top.strip()).resolve() != root.resolve():
        return CodeVersion(sha, count)
    commit = _git(root, "rev-parse", "HEAD")
    status = _git(root, "status", "--porcelain=v1")
    if commit is None or status is None:
        return CodeVersion(sha, count)
    lines = [ln for ln in status.splitlines() if ln.strip()]
    untracked = [ln[3:] for ln in lines if ln.startswith("??")]
    changed = [ln[3:] for ln in lines if not ln.startswith("??")]
    prefix = package_dir.name + "/"
    inside = [u for u in untracked if u.startswith(prefix)]
    return CodeVersion(
        sha,
        count,
        git_commit=commit.strip(),
        git_dirty=bool(changed or inside),
        git_untracked=len(untracked),
        git_changed=tuple(changed[:20]),
        package_untracked=tuple(inside[:20]),
    )


def distribution_version(name: str) -> str | None:
    """The installed version of distribution ``name``, or None."""
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return None


def _field(meta: md.PackageMetadata, name: str) -> str:
    """One metadata field ("" when absent)."""
    values = meta.get_all(name) or []
    return str(values[0]) if values else ""


def _licence(meta: md.PackageMetadata) -> str:
    expression = _field(meta, "License-Expression")
    if expression:
        return str(expression)
    classifiers = [
        c.split("::")[-1].strip()
        for c in (meta.get_all("Classifier") or [])
        if c.startswith("License ::")
    ]
    classifiers = [c for c in classifiers if c != "OSI Approved"]
    field = _field(meta, "License").strip()
    if field and "\n" not in field and len(field) <= 60 and field.upper() != "UNKNOWN":
        return field
    if classifiers:
        return ", ".join(dict.fromkeys(classifiers))
    if field and field.upper() != "UNKNOWN":
        first = field.splitlines()[0].strip()
        return (first[:57] + "…") if len(first) > 60 else first
    return "not stated in its metadata"


def _requirements(dist: md.Distribution, *, with_extras: bool) -> list[tuple[str, str | None]]:
    """(name, extra) for each requirement of ``dist`` (extras only when ``with_extras``)."""
    out = []
    for req in dist.requires or []:
        name = _NAME.match(req)
        if name is None:
            continue
        extra = _EXTRA.search(req)
        if extra is not None and not with_extras:
            continue
        out.append((name.group(1), extra.group(1) if extra else None))
    return out


def _via(extras: set[str]) -> str:
    """``core`` for a base requirement, else the extras that name it (``all`` only if alone)."""
    if "core" in extras:
        return "core"
    named = sorted(extras - {"all"}) or sorted(extras)
    return "extra " + ", ".join(named)


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def third_party(project: str = PROJECT) -> list[Distribution]:
    """Every installed distribution ``project`` depends on, transitively, with its licence.

    The project's own requirements are followed with all its extras (those installed); the
    requirements of its dependencies without theirs. When ``project`` is not installed as a
    distribution (run from a source tree), every distribution of the environment is listed.
    """
    try:
        root = md.distribution(project)
    except md.PackageNotFoundError:
        return _environment()
    found: dict[str, Distribution] = {}
    direct: dict[str, tuple[str, set[str]]] = {}
    for name, extra in _requirements(root, with_extras=True):
        if _canonical(name) == _canonical(project):
            continue
        entry = direct.setdefault(_canonical(name), (name, set()))
        entry[1].add(extra or "core")
    queue: list[tuple[str, str]] = [(name, _via(extras)) for name, extras in direct.values()]
    while queue:
        name, via = queue.pop(0)
        key = _canonical(name)
        if key in found:
            continue
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            continue
        meta = dist.metadata
        found[key] = Distribution(
            _field(meta, "Name") or name,
            dist.version,
            _licence(meta),
            via,
            _field(meta, "Summary"),
        )
        for sub, _ in _requirements(dist, with_extras=False):
            if _canonical(sub) not in found:
                queue.append((sub, _field(meta, "Name") or name))
    return sorted(found.values(), key=lambda d: d.name.lower())


def _environment() -> list[Distribution]:
    out: dict[str, Distribution] = {}
    for dist in md.distributions():
        meta = dist.metadata
        name = _field(meta, "Name")
        if not name or _canonical(name) == _canonical(PROJECT):
            continue
        out.setdefault(
            _canonical(name),
            Distribution(
                name, dist.version, _licence(meta), "environment", _field(meta, "Summary")
            ),
        )
    return sorted(out.values(), key=lambda d: d.name.lower())


def platform_summary() -> dict[str, str]:
    """The Python and operating system that build the report."""
    return {
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "platform": platform.platform(),
        "executable": sys.executable,
    }
