"""Old deep import paths of moved modules: the same module, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
import warnings
from collections.abc import Iterator

import pytest

import medvla_safety
from medvla_safety import _moved

TARGET = "medvla_safety.runtime.audit"  # a package with submodules, wherever it lives


@pytest.fixture
def fake_move(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    old = "medvla_safety.old_place_for_the_test"
    monkeypatch.setitem(_moved.MOVED, old, TARGET)
    yield old
    for name in [n for n in sys.modules if n.startswith(old)]:
        del sys.modules[name]


def test_an_old_path_is_the_module_at_its_new_path_and_warns(fake_move: str) -> None:
    new = importlib.import_module(f"{TARGET}.records")
    with pytest.warns(DeprecationWarning, match=re.escape(f"{fake_move} moved to {TARGET}")):
        old = importlib.import_module(fake_move)
    assert old is sys.modules[TARGET]
    with pytest.warns(DeprecationWarning, match=re.escape(f"moved to {TARGET}.records")):
        deep = importlib.import_module(f"{fake_move}.records")
    assert deep is new
    # the module keeps its own identity: no second copy, its spec names the new path
    assert deep.__spec__ is not None
    assert deep.__name__ == deep.__spec__.name == f"{TARGET}.records"
    assert deep.__all__ == new.__all__ and deep.__all__


def test_only_the_tables_paths_are_aliased() -> None:
    assert importlib.util.find_spec("medvla_safety.no_such_module") is None
    assert _moved.new_name("medvla_safety.errors") is None
    assert _moved.new_name("json") is None
    assert _moved._FINDER in sys.meta_path  # installed by importing medvla_safety


def test_the_facade_does_not_warn() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert medvla_safety.Gate.__name__ == "Gate"
        assert callable(medvla_safety.load_spec)


@pytest.mark.parametrize("old", sorted(_moved.MOVED))
def test_every_moved_path_still_imports(old: str) -> None:
    new = _moved.MOVED[old]
    target = importlib.import_module(new)
    was = sys.modules.pop(old, None)
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            assert importlib.import_module(old) is target
        # (its parent's alias may warn too, when the parent moved with it)
        said = [str(w.message) for w in seen if w.category is DeprecationWarning]
        assert any(m.startswith(f"{old} moved to {new}:") for m in said), said
    finally:
        sys.modules.pop(old, None)
        if was is not None:
            sys.modules[old] = was


@pytest.mark.parametrize("old", sorted(_moved.GONE))
def test_a_path_that_left_the_kernel_fails_naming_where_it_went(old: str) -> None:
    sys.modules.pop(old, None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # its parent's alias may warn
        with pytest.raises(ModuleNotFoundError, match="left the kernel: it is now") as info:
            importlib.import_module(old)
    assert info.value.name == old
    assert old not in sys.modules
