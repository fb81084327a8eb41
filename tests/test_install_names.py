"""The wheel installs only names that are this project's own (issue 24 §2).

The folders ``policy/`` and ``sim/`` hold the packages ``medvla_policy`` and ``medvla_sim``; a
wheel that installed the generic top-level names ``policy`` or ``sim`` would shadow (or be
shadowed by) any user's module of that name. These tests build the real wheel with the
project's build backend and read what it would install.
"""

from __future__ import annotations

import importlib.util
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OWN = {"medvla_safety", "medvla_policy", "medvla_sim"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    wheel_builder = pytest.importorskip("hatchling.builders.wheel")
    out = tmp_path_factory.mktemp("wheel")
    (path,) = wheel_builder.WheelBuilder(str(ROOT)).build(directory=str(out), versions=["standard"])
    return zipfile.ZipFile(path)


def test_the_wheel_installs_only_the_projects_own_top_level_names(wheel: zipfile.ZipFile) -> None:
    tops = {n.split("/")[0] for n in wheel.namelist()}
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    assert tops - dist_info == OWN
    assert not {"policy", "sim"} & tops


def test_the_wheel_carries_every_module_of_both_folders(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    for folder, package in (("policy", "medvla_policy"), ("sim", "medvla_sim")):
        src = ROOT / folder / package
        modules = {p.relative_to(ROOT / folder).as_posix() for p in src.rglob("*.py")}
        assert modules, f"no modules under {src}"
        assert modules <= names, sorted(modules - names)[:5]
    # the built-in specs travel inside the kernel package
    assert "medvla_safety/_specs/electrode_implantation.yaml" in names


def test_the_entry_points_name_the_installed_packages(wheel: zipfile.ZipFile) -> None:
    (ep,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    targets = [
        line.split("=", 1)[1].strip().split(":")[0]
        for line in wheel.read(ep).decode().splitlines()
        if "=" in line
    ]
    assert targets
    for target in targets:
        assert target.split(".")[0] in OWN, target
        assert importlib.util.find_spec(target) is not None, target  # it resolves here
