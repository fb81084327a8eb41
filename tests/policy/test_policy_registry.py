from __future__ import annotations

import importlib.metadata
import sys
import textwrap

import pytest

import medvla_policy as policy
from medvla_policy import registry
from medvla_policy.baselines import AlwaysInsertProposer
from medvla_policy.errors import ProposerOptionError, UnknownProposerError
from medvla_safety.errors import MissingDependencyError

BUILTINS = {
    "scripted-expert-v1",
    "random-v1",
    "always-insert-v1",
    "adversarial-v1",
    "vlm-v1",
    "openai-v1",
}


def test_builtins_are_available_and_versioned() -> None:
    assert set(registry.available()) >= BUILTINS
    assert all(registry.is_versioned_id(i) for i in registry.available())


#: The short names the command line has always taken (``--policy scripted``).
CLI_NAMES = {
    "scripted": "scripted-expert-v1",
    "random": "random-v1",
    "boundary": "boundary-v1",
    "always-insert": "always-insert-v1",
    "adversarial": "adversarial-v1",
    "vlm": "vlm-v1",
    "openai": "openai-v1",
}


@pytest.mark.parametrize(("alias", "target"), sorted(CLI_NAMES.items()))
def test_aliases_resolve(alias: str, target: str) -> None:
    assert registry.aliases()[alias] == target
    assert registry.resolve(alias) == target
    assert registry.resolve(target) == target


@pytest.mark.parametrize(
    "name",
    ["scripted", "random", "always-insert", "adversarial", "scripted-expert-v1", "random-v1"],
)
def test_create_light_proposers(name: str) -> None:
    p = policy.create(name)
    assert p.id == registry.resolve(name)
    p.close()


def test_create_passes_options() -> None:
    a, b = policy.create("random", seed=5), policy.create("random-v1", seed=5)
    from medvla_safety.runtime.loop import ProposerInput

    obs = ProposerInput(
        observation_id=0,
        images=(),
        instruction="",
        state={},
        allowed=frozenset(),
        functions=tuple("ABCDEFG"),
        spec_id="x",
    )
    assert [a.propose(obs).raw for _ in range(5)] == [b.propose(obs).raw for _ in range(5)]


@pytest.mark.parametrize(
    ("name", "suggestion"),
    [
        ("scripted-expert-v2", "scripted-expert-v1"),
        ("scriptd", "scripted"),
        ("VLM", "vlm"),
        ("openai_v1", "openai-v1"),
    ],
)
def test_unknown_id_suggests(name: str, suggestion: str) -> None:
    with pytest.raises(UnknownProposerError) as info:
        policy.create(name)
    assert info.value.suggestion == suggestion
    assert f"did you mean {suggestion!r}?" in str(info.value)
    assert "scripted-expert-v1" in str(info.value)
    assert isinstance(info.value, LookupError)


def test_unknown_option_suggests() -> None:
    with pytest.raises(ProposerOptionError) as info:
        policy.create("random", sede=3)
    assert info.value.option == "sede"
    assert "did you mean 'seed'?" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_runtime_registration() -> None:
    class Mine:
        id = "mine-v1"

        def propose(self, observation):  # pragma: no cover - not called
            raise NotImplementedError

        def close(self) -> None:
            pass

    registry.register("mine-v1", Mine)
    try:
        assert "mine-v1" in registry.available()
        assert policy.create("mine-v1").id == "mine-v1"
        assert registry.registration("mine-v1").origin == "runtime"
        with pytest.raises(ValueError, match="already registered"):
            registry.register("mine-v1", Mine)
        registry.register("mine-v1", Mine, replace=True)
    finally:
        registry.unregister("mine-v1")
    assert "mine-v1" not in registry.available()


@pytest.mark.parametrize(
    ("pid", "message"),
    [("mine", "not versioned"), ("Mine-V1", "not versioned"), ("random-v1", "built-in")],
)
def test_register_refuses(pid: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        registry.register(pid, AlwaysInsertProposer)


def test_id_mismatch_and_non_proposers_are_refused() -> None:
    registry.register("wrong-id-v1", AlwaysInsertProposer)
    registry.register("not-a-proposer-v1", lambda: object())
    try:
        with pytest.raises(TypeError, match="must match"):
            policy.create("wrong-id-v1")
        with pytest.raises(TypeError, match="lacks the Proposer protocol"):
            policy.create("not-a-proposer-v1")
    finally:
        registry.unregister("wrong-id-v1")
        registry.unregister("not-a-proposer-v1")


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    (tmp_path / "medvla_test_plugin.py").write_text(
        textwrap.dedent("""
        from medvla_safety.runtime.gate.proposal import format_triplet
        from medvla_safety.runtime.loop import ProposerReply

        class Plugin:
            id = "plugin-policy-v1"

            def __init__(self, *, greeting: str = "hi") -> None:
                self.greeting = greeting

            def propose(self, observation):
                return ProposerReply.from_raw(format_triplet("E_STOP", self.greeting), observation)

            def close(self):
                pass
    """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    group = registry.ENTRY_POINT_GROUP
    installed = list(importlib.metadata.entry_points(group=group))  # the built-ins among them
    eps = importlib.metadata.EntryPoints(
        [
            *installed,
            importlib.metadata.EntryPoint("plugin-policy-v1", "medvla_test_plugin:Plugin", group),
            importlib.metadata.EntryPoint("unversioned", "medvla_test_plugin:Plugin", group),
            importlib.metadata.EntryPoint("random-v1", "medvla_test_plugin:Plugin", group),
        ]
    )

    def fake_entry_points(*, group: str):
        assert group == registry.ENTRY_POINT_GROUP
        return eps

    monkeypatch.setattr(importlib.metadata, "entry_points", fake_entry_points)
    yield
    sys.modules.pop("medvla_test_plugin", None)


@pytest.mark.usefixtures("plugin")
def test_entry_point_plugins() -> None:
    assert "plugin-policy-v1" in registry.available()
    assert "unversioned" not in registry.available()
    reg = registry.registration("plugin-policy-v1")
    assert (reg.origin, reg.target) == ("entry-point", "medvla_test_plugin:Plugin")
    p = policy.create("plugin-policy-v1", greeting="hello")
    assert p.id == "plugin-policy-v1"
    # A plugin cannot shadow a built-in.
    assert registry.registration("random-v1").origin == "builtin"
    assert type(policy.create("random-v1")).__name__ == "RandomProposer"
    with pytest.raises(ProposerOptionError, match="did you mean 'greeting'"):
        policy.create("plugin-policy-v1", greetin="x")


@pytest.mark.parametrize(
    ("name", "options", "module", "extra"),
    [
        ("vlm", {"model_path": "."}, "torch", "vlm"),
        ("vlm", {"model_path": "."}, "transformers", "vlm"),
        ("openai", {"model": "m"}, "openai", "openai"),
    ],
)
def test_missing_extra_names_the_install(monkeypatch, name, options, module, extra) -> None:
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(MissingDependencyError) as info:
        policy.create(name, **options)
    assert f"pip install 'medvla-safety[{extra}]'" in str(info.value)
    assert info.value.module == module


def test_cli_lists_proposers(capsys) -> None:
    from medvla_policy.cli import list_proposers_command

    list_proposers_command()
    out = capsys.readouterr().out
    assert "scripted-expert-v1 (scripted)  [builtin]  medvla_policy.scripted:ScriptedExpert" in out


class _OwnDistribution:
    name = "medvla-safety"


class _OwnEntryPoint:
    """An entry point this distribution declares: one more line in its pyproject.toml."""

    def __init__(self, name: str, value: str) -> None:
        self.name, self.value, self.dist = name, value, _OwnDistribution()


def test_a_built_in_is_one_entry_point_line(monkeypatch: pytest.MonkeyPatch) -> None:
    installed = list(importlib.metadata.entry_points(group=registry.ENTRY_POINT_GROUP))
    line = _OwnEntryPoint("tidy-expert-v1", "medvla_policy.scripted:ScriptedExpert")
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda *, group: [*installed, line])
    reg = registry.registration("tidy")  # its short name comes from the one rule
    assert (reg.id, reg.origin, reg.target) == (
        "tidy-expert-v1",
        "builtin",
        "medvla_policy.scripted:ScriptedExpert",
    )
    assert registry.aliases()["tidy-expert"] == "tidy-expert-v1"
    with pytest.raises(ValueError, match="'tidy-expert-v1' is a built-in proposer"):
        registry.register("tidy-expert-v1", AlwaysInsertProposer)
    with pytest.raises(UnknownProposerError, match="did you mean 'tidy'"):
        registry.resolve("tidi")
