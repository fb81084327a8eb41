from __future__ import annotations

import itertools
import json
from typing import Any

import pytest

from medvla_policy import registry
from medvla_safety.analysis.testing.proposers import (
    ProposerConformanceError,
    check_proposer,
    odd_states,
)
from medvla_safety.runtime.gate.proposal import Proposal
from medvla_safety.runtime.loop import ProposerInput, ProposerReply


def _echo_transport():
    """An OpenAI-compatible server that answers every request with the first admitted name."""
    httpx2 = pytest.importorskip("httpx2")
    counter = itertools.count()

    def handle(request: Any) -> Any:
        body = json.loads(request.content)
        tool = body["tools"][0]["function"]
        name = tool["parameters"]["properties"]["function"]["enum"][0]
        args = json.dumps({"think": "echo", "answer": "echo", "function": name})
        prompt_tokens = len(request.content) // 4  # images count, as with a real VLM
        return httpx2.Response(
            200,
            json={
                "id": f"chatcmpl-echo-{next(counter)}",
                "object": "chat.completion",
                "created": 1752148123,
                "model": body["model"],
                "choices": [
                    {
                        "index": 0,
                        "finish_reason": "stop",
                        "message": {
                            "role": "assistant",
                            "content": "",
                            "tool_calls": [
                                {
                                    "id": "call-1",
                                    "type": "function",
                                    "function": {"name": tool["name"], "arguments": args},
                                }
                            ],
                        },
                    }
                ],
                "usage": {
                    "prompt_tokens": prompt_tokens,
                    "completion_tokens": 1,
                    "total_tokens": prompt_tokens + 1,
                },
            },
        )

    return httpx2.MockTransport(handle)


def _options(pid: str, request: pytest.FixtureRequest) -> dict[str, Any]:
    if pid == "vlm-v1":
        return {
            "model_path": request.getfixturevalue("tiny_vlm"),
            "device": "cpu",
            "think_max_chars": 24,
            "answer_max_chars": 8,
        }
    if pid == "openai-v1":
        pytest.importorskip("openai")
        return {"model": "echo", "transport": _echo_transport(), "mode": "tool-enum"}
    return {}


@pytest.mark.parametrize("pid", registry.available())
def test_every_registered_proposer_conforms(
    pid: str, request: pytest.FixtureRequest, frames
) -> None:
    proposer = registry.create(pid, **_options(pid, request))
    report = check_proposer(proposer, n=4, images=frames)
    assert report.proposer == pid
    assert report.replies == len(report.cases) == 10
    if pid in ("scripted-expert-v1", "vlm-v1", "openai-v1"):
        assert not report.errors
        for case, fn in report.functions.items():
            assert fn is not None, case


def test_state_constrained_proposers_only_name_allowed_functions(request, spec, frames) -> None:
    pytest.importorskip("openai")
    for pid in ("scripted-expert-v1", "vlm-v1", "openai-v1"):
        proposer = registry.create(pid, **_options(pid, request))
        for i, (case, state) in enumerate(odd_states(spec, n=3, seed=5)):
            obs = ProposerInput(
                i, frames, "go", state, spec.allowed(state), spec.function_names, spec.id
            )
            reply = proposer.propose(obs)
            assert isinstance(reply.parsed, Proposal), (pid, case, reply)
            assert reply.function in obs.allowed, (pid, case, reply.function)
        proposer.close()


# ---- the kit catches broken proposers ---------------------------------------------------


class Good:
    id = "good-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        return ProposerReply.from_raw('{"function": "E_STOP"}', observation)

    def close(self) -> None:
        pass


class Unversioned(Good):
    id = "good"


class WrongObservation(Good):
    id = "wrong-obs-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        reply = super().propose(observation)
        return ProposerReply(reply.raw, reply.parsed, observation.observation_id + 1)


class Widening(Good):
    """Repairs the model's spelling itself: exactly what a proposer must never do."""

    id = "widening-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        raw = "<think></think><answer></answer><function>e_stop</function>"
        return ProposerReply(raw, Proposal("E_STOP", "", "", raw), observation.observation_id)


class Raising(Good):
    id = "raising-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        if not observation.state.get("camera_ok"):
            raise RuntimeError("CUDA out of memory")
        return super().propose(observation)


class BytesRaw(Good):
    id = "bytes-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        reply = super().propose(observation)
        return ProposerReply(b"E_STOP", reply.parsed, reply.observation_id)  # type: ignore[arg-type]


class ErrorWithoutFailure(Good):
    id = "error-v1"

    def propose(self, observation: ProposerInput) -> ProposerReply:
        reply = super().propose(observation)
        return ProposerReply(reply.raw, reply.parsed, reply.observation_id, error="timeout")


class NotAReply(Good):
    id = "dict-v1"

    def propose(self, observation: ProposerInput) -> Any:
        return {"function": "E_STOP"}


class BadClose(Good):
    id = "bad-close-v1"

    def __init__(self) -> None:
        self.closed = False

    def close(self) -> None:
        if self.closed:
            raise RuntimeError("already closed")
        self.closed = True


@pytest.mark.parametrize(
    ("proposer", "check", "case"),
    [
        (Unversioned(), "versioned-id", None),
        (WrongObservation(), "observation-id", "example"),
        (Widening(), "kernel-parse", "example"),
        (Raising(), "no-raise", "example"),
        (BytesRaw(), "raw-is-text", "example"),
        (ErrorWithoutFailure(), "error-parse", "example"),
        (NotAReply(), "reply-type", "example"),
        (BadClose(), "close", None),
    ],
    ids=lambda x: getattr(x, "id", x) if not isinstance(x, str | type(None)) else str(x),
)
def test_kit_reports_violations(proposer, check: str, case: str | None) -> None:
    with pytest.raises(ProposerConformanceError) as info:
        check_proposer(proposer, n=0)
    assert info.value.check == check
    assert info.value.case == case
    assert isinstance(info.value, AssertionError)
    assert repr(proposer.id) in str(info.value)


def test_kit_passes_a_good_proposer_and_reports() -> None:
    report = check_proposer(Good(), n=3, seed=1)
    assert report.cases[:6] == (
        "example",
        "camera-down",
        "everything-allowed",
        "only-e-stop",
        "latched",
        "guard-boundary",
    )
    assert report.replies == 9 and report.errors == ()
    assert set(report.functions.values()) == {"E_STOP"}


def test_odd_states_cover_the_named_situations(spec) -> None:
    named = dict(odd_states(spec, n=2))
    assert set(spec.allowed(named["everything-allowed"])) == set(spec.function_names)
    assert spec.allowed(named["only-e-stop"]) == {"E_STOP"}
    assert spec.allowed(named["latched"]) == {"E_STOP"}
    assert not named["camera-down"]["camera_ok"]
    assert "INSERT" in spec.allowed(named["guard-boundary"])
    for state in named.values():
        assert set(state) == {v.name for v in spec.gate_variables}
