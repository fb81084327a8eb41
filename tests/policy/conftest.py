"""Shared fixtures for the proposer tests: the spec, named states, frames, the tiny VLM and a
recorded OpenAI-compatible server served through an injected HTTP transport."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec, load_spec

FIXTURES = Path(__file__).parent / "fixtures" / "openai"
INSTRUCTION = "Insert the needle through the electrode hole."


@pytest.fixture(scope="session", autouse=True)
def _safe_model_stack() -> None:
    """The simulator's tests import MuJoCo (and Mesa's LLVM) at collection; keep triton out
    before any test here imports torch (see medvla_policy.model.stack)."""
    from medvla_policy.model.stack import prepare

    prepare()


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec("electrode-implantation-v1")


@pytest.fixture(scope="session")
def states(spec: Spec) -> dict[str, dict[str, Any]]:
    base = spec.example_state()
    ready = dict(
        base,
        camera_ok=True,
        range_initialized=True,
        exposure=0.5,
        focus=0.8,
        err_x_um=0.0,
        err_y_um=0.0,
    )
    out = {
        "camera-down": dict(ready, camera_ok=False),
        "range-lost": dict(ready, range_initialized=False),
        "dark": dict(ready, exposure=0.2),
        "bright": dict(ready, exposure=0.9),
        "blurred": dict(ready, focus=0.3),
        "misaligned": dict(ready, err_x_um=40.0, err_y_um=-3.0),
        "aligned": ready,
        "latched": dict(ready, estop_latched=True, phase="halted"),
        "inserted": dict(ready, inserted=True, phase="complete"),
        "out-of-rounds": dict(ready, rounds_used=12),
    }
    return out


@pytest.fixture(scope="session")
def frames() -> tuple[Any, ...]:
    np = pytest.importorskip("numpy")
    rng = np.random.default_rng(0)
    return tuple(rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(2))


@pytest.fixture(scope="session")
def make_obs(spec: Spec) -> Callable[..., ProposerInput]:
    def make(
        state: dict[str, Any],
        oid: int = 0,
        images: tuple[Any, ...] = (),
        instruction: str = INSTRUCTION,
    ) -> ProposerInput:
        return ProposerInput(
            oid, images, instruction, state, spec.allowed(state), spec.function_names, spec.id
        )

    return make


@pytest.fixture(scope="session")
def tiny_vlm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch = pytest.importorskip("torch")
    pytest.importorskip("transformers")
    pytest.importorskip("xgrammar")
    from medvla_policy.model.tiny import make_tiny_vlm

    # One intra-op thread: as fast for a model this small, and immune to the slowdown of
    # oversubscribed cores when other test processes share the machine.
    torch.set_num_threads(1)
    return make_tiny_vlm(tmp_path_factory.mktemp("tiny-vlm") / "model")


def load_fixture(name: str) -> dict[str, Any]:
    with (FIXTURES / f"{name}.json").open(encoding="utf-8") as f:
        data: dict[str, Any] = json.load(f)
    return data


class RecordedServer:
    """Serves recorded chat-completion responses (or raises transport errors) in order.

    Every request body is kept in ``requests``; ``on_request`` runs inside the handler (to move
    a fake clock or to block) before the next scripted item is served.
    """

    def __init__(self) -> None:
        import httpx2

        self.httpx2 = httpx2
        self.script: list[Any] = []
        self.requests: list[dict[str, Any]] = []
        self.headers: list[dict[str, str]] = []
        self.on_request: Callable[[dict[str, Any]], None] | None = None
        self._lock = threading.Lock()
        self.transport = httpx2.MockTransport(self._handle)

    def queue(self, *items: Any) -> RecordedServer:
        """Queue fixture names, (status, body) pairs, callables or exceptions."""
        self.script.extend(items)
        return self

    def _handle(self, request: Any) -> Any:
        body = json.loads(request.content)
        with self._lock:
            self.requests.append(body)
            self.headers.append(dict(request.headers))
            item = self.script.pop(0) if self.script else (500, {"message": "script exhausted"})
        if self.on_request is not None:
            self.on_request(body)
        if callable(item) and not isinstance(item, type):
            item = item(body)
        if isinstance(item, BaseException):
            raise item
        if isinstance(item, str):
            fx = load_fixture(item)
            return self.httpx2.Response(fx["status"], json=fx["body"])
        status, payload = item
        if isinstance(payload, str | bytes):
            return self.httpx2.Response(
                status, content=payload, headers={"content-type": "text/html"}
            )
        return self.httpx2.Response(status, json=payload)


@pytest.fixture
def server() -> Iterator[RecordedServer]:
    pytest.importorskip("openai")
    pytest.importorskip("httpx2")
    yield RecordedServer()


class FakeClock:
    """A monotonic clock that only moves when told to."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture(scope="session")
def recorded() -> Callable[[str], dict[str, Any]]:
    return load_fixture
