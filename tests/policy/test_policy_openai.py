from __future__ import annotations

import base64
import io
import json
import threading

import pytest

from medvla_safety.runtime.gate.proposal import ParseFailure, Proposal, parse_proposal

pytest.importorskip("openai")
httpx2 = pytest.importorskip("httpx2")


def make(server, clock=None, **options):
    from medvla_policy.openai_compat import OpenAICompatibleProposer

    kw = {"model": "Qwen/Qwen2.5-VL-3B-Instruct", "transport": server.transport}
    if clock is not None:
        kw.update(clock=clock, sleep=clock.sleep)
    else:
        kw.update(sleep=lambda s: None)
    kw.update(options)
    return OpenAICompatibleProposer(**kw)


@pytest.mark.parametrize(
    ("fixture", "mode"),
    [
        ("vllm_tool_enum", "tool-enum"),
        ("sglang_tool_enum", "tool-enum"),
        ("ollama_tool_enum", "tool-enum"),
        ("llamacpp_tool_enum", "tool-enum"),
        ("vllm_tools_required", "tools"),
        ("sglang_json_schema", "json-schema"),
        ("vllm_text", "text"),
        ("llamacpp_text", "text"),
    ],
)
def test_recorded_servers(server, make_obs, states, frames, spec, recorded, fixture, mode) -> None:
    assert recorded(fixture)["mode"] == mode
    p = make(server.queue(fixture), mode=mode)
    obs = make_obs(states["camera-down"], images=frames)
    reply = p.propose(obs)
    assert reply.error is None, reply.error
    assert isinstance(reply.parsed, Proposal), reply.parsed
    assert reply.function == "RESTART_CAMERA" or (
        fixture == "sglang_tool_enum" and reply.function == "REINITIALIZE_RANGE"
    )
    assert reply.parsed == parse_proposal(reply.raw, spec.function_names)
    assert reply.observation_id == obs.observation_id
    assert reply.meta["mode"] == mode and reply.meta["attempts"] == 1
    assert reply.meta["prompt_tokens"] > 1000
    if mode in ("tool-enum", "json-schema"):
        assert reply.parsed.format == "json" and reply.parsed.think
    p.close()


def test_request_shape_tool_enum(server, make_obs, states, frames, spec) -> None:
    p = make(server.queue("vllm_tool_enum"), seed=5, temperature=0.0)
    obs = make_obs(states["camera-down"], images=frames)
    p.propose(obs)
    req = server.requests[0]
    allowed = [f for f in spec.function_names if f in obs.allowed]
    tool = req["tools"][0]["function"]
    assert tool["name"] == "propose_function"
    assert tool["parameters"]["properties"]["function"]["enum"] == allowed
    assert tool["parameters"]["additionalProperties"] is False
    assert req["tool_choice"] == {"type": "function", "function": {"name": "propose_function"}}
    assert (req["seed"], req["temperature"]) == (5, 0.0)
    system, user = req["messages"]
    assert system["role"] == "system" and "Functions:" in system["content"]
    parts = user["content"]
    assert [c["type"] for c in parts] == ["image_url", "image_url", "text"]
    assert "Executable now, F(s_t): " + ", ".join(allowed) in parts[2]["text"]
    from PIL import Image

    url = parts[0]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    with Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))) as img:
        assert img.size == (80, 60)
    assert server.headers[0]["authorization"] == "Bearer EMPTY"


def test_request_shape_tools_and_syntax(server, make_obs, states, spec) -> None:
    p = make(server.queue("vllm_tools_required"), mode="tools", constraint="syntax")
    p.propose(make_obs(states["camera-down"]))
    req = server.requests[0]
    assert [t["function"]["name"] for t in req["tools"]] == list(spec.function_names)
    assert req["tool_choice"] == "required"
    assert req["tools"][0]["function"]["parameters"] == {
        "type": "object",
        "properties": {},
        "additionalProperties": False,
    }
    assert req["tools"][6]["function"]["description"] == spec.functions["INSERT"].description


def test_request_shape_json_schema(server, make_obs, states) -> None:
    p = make(server.queue("sglang_json_schema"), mode="json-schema", think_max_chars=50)
    p.propose(make_obs(states["latched"]))
    rf = server.requests[0]["response_format"]
    assert rf["type"] == "json_schema" and rf["json_schema"]["strict"] is True
    props = rf["json_schema"]["schema"]["properties"]
    assert props["function"]["enum"] == ["E_STOP"]
    assert props["think"]["maxLength"] == 50
    assert "tools" not in server.requests[0]


def test_text_mode_sends_neither_tools_nor_schema(server, make_obs, states) -> None:
    p = make(server.queue("llamacpp_text"), mode="text", extra_body={"cache_prompt": True})
    p.propose(make_obs(states["camera-down"]))
    req = server.requests[0]
    assert "tools" not in req and "response_format" not in req
    assert req["cache_prompt"] is True


@pytest.mark.parametrize("error_fixture", ["vllm_error_400", "llamacpp_error_400"])
def test_auto_falls_back_and_remembers(server, make_obs, states, error_fixture) -> None:
    p = make(server.queue(error_fixture, "sglang_json_schema", "sglang_json_schema"))
    r1 = p.propose(make_obs(states["camera-down"], oid=1))
    assert r1.function == "RESTART_CAMERA" and r1.meta["mode"] == "json-schema"
    assert "HTTP 400" in r1.meta["unsupported"][0]
    assert p.active_mode == "json-schema"
    r2 = p.propose(make_obs(states["camera-down"], oid=2))
    assert r2.meta["mode"] == "json-schema"
    assert len(server.requests) == 3
    assert "tools" in server.requests[0] and "response_format" in server.requests[2]


def test_auto_down_to_text(server, make_obs, states) -> None:
    p = make(server.queue("vllm_error_400", "llamacpp_error_400", "llamacpp_text"))
    r = p.propose(make_obs(states["camera-down"]))
    assert r.function == "RESTART_CAMERA" and r.meta["mode"] == "text"


def test_no_supported_mode(server, make_obs, states) -> None:
    not_implemented = (501, {"error": {"message": "chat completions are not implemented"}})
    p = make(server.queue("vllm_error_400", "llamacpp_error_400", not_implemented))
    r = p.propose(make_obs(states["camera-down"]))
    assert r.error and "supports none of the request modes" in r.error
    assert "text: HTTP 501: chat completions are not implemented" in r.error
    assert r.function is None and p.active_mode is None


def test_text_mode_refusal_is_about_the_request(server, make_obs, states) -> None:
    """Text mode asks for no feature: its 400 is the request's fault, with the server's words."""
    bad = (400, {"object": "error", "message": "temperature must be non-negative", "code": 400})
    p = make(server.queue("vllm_error_400", "llamacpp_error_400", bad))
    r = p.propose(make_obs(states["camera-down"]))
    assert r.error == "server refused the request (HTTP 400: temperature must be non-negative)"
    assert len(r.meta["unsupported"]) == 2 and p.active_mode is None


def test_wrong_model_name_is_not_an_unsupported_mode(server, make_obs, states) -> None:
    p = make(server.queue("tfserve_wrong_model"))
    r = p.propose(make_obs(states["camera-down"]))
    assert r.error == (
        "server refused the request (HTTP 400: Server is pinned to '/tmp/oa_tiny'; "
        "requested 'Qwen/Qwen2.5-VL-3B-Instruct'.)"
    )
    assert len(server.requests) == 1 and p.active_mode is None


def test_over_long_prompt_fails_one_decision_and_is_not_remembered(
    server, make_obs, states
) -> None:
    """The tools make the prompt longer than --max-model-len: that decision fails closed with
    the server's reason, and the next one asks with tools again."""
    p = make(server.queue("tfserve_prompt_too_long", "vllm_tool_enum"))
    r1 = p.propose(make_obs(states["camera-down"], oid=1))
    assert r1.error is not None and "The prompt has 1695 tokens" in r1.error
    assert r1.error.startswith("server refused the request (HTTP 400:")
    assert p.active_mode is None and len(server.requests) == 1
    r2 = p.propose(make_obs(states["camera-down"], oid=2))
    assert r2.error is None and r2.meta["mode"] == "tool-enum" and "unsupported" not in r2.meta
    assert "tools" in server.requests[1]


def test_feature_422_moves_on(server, make_obs, states) -> None:
    unexpected = (422, {"detail": "Unexpected fields in the request: {'response_format'}"})
    validation = (
        422,
        {"detail": [{"type": "missing", "loc": ["body", "tools", 0], "msg": "Field required"}]},
    )
    p = make(server.queue(validation, unexpected, "vllm_text"))
    r = p.propose(make_obs(states["camera-down"]))
    assert r.function == "RESTART_CAMERA" and r.meta["mode"] == "text"
    assert r.meta["unsupported"] == [
        "tool-enum: HTTP 422: body.tools.0: Field required",
        "json-schema: HTTP 422: Unexpected fields in the request: {'response_format'}",
    ]


def test_timeout_retries_then_fails_closed(server, clock, make_obs, states) -> None:
    server.queue(*[httpx2.ReadTimeout("read timed out") for _ in range(3)])
    p = make(server, clock, max_retries=2, retry_backoff_s=0.25, timeout_s=30)
    r = p.propose(make_obs(states["aligned"]))
    assert r.error == "no answer after 3 attempt(s); last error: request timed out"
    assert r.parsed.code == "proposer-error" and r.function is None
    assert clock.sleeps == [0.25, 0.5]
    assert len(server.requests) == 3


def test_retry_on_connection_error_and_5xx_then_success(server, clock, make_obs, states) -> None:
    server.queue(
        httpx2.ConnectError("connection refused"),
        "vllm_error_500",
        (502, "<html><body>502 Bad Gateway</body></html>"),
        "vllm_tool_enum",
    )
    p = make(server, clock, max_retries=3)
    r = p.propose(make_obs(states["camera-down"]))
    assert r.error is None and r.function == "RESTART_CAMERA"
    assert r.meta["attempts"] == 4


def test_retries_are_bounded_by_the_deadline(server, clock, make_obs, states) -> None:
    def slow(body):
        clock.now += 4.0
        return httpx2.ReadTimeout("slow")

    server.queue(slow, slow, slow, slow, slow)
    p = make(server, clock, max_retries=10, retry_backoff_s=1.0, timeout_s=10)
    r = p.propose(make_obs(states["aligned"]))
    assert r.error is not None and "timed out" in r.error
    assert len(server.requests) <= 3


def test_the_servers_own_error_text_is_kept(server, make_obs, states) -> None:
    """transformers serve answers 503 {"error": "<text>"} when its model's process died."""
    server.queue(*["tfserve_engine_dead_503"] * 3)
    r = make(server, max_retries=2).propose(make_obs(states["aligned"]))
    assert r.error == (
        "no answer after 3 attempt(s); last error: HTTP 503: "
        "The model's process crashed (exit code -9)."
    )
    server.queue((503, "<html><body>upstream down</body></html>"))
    r = make(server, max_retries=0).propose(make_obs(states["aligned"], oid=1))
    assert r.error is not None
    assert r.error.endswith("HTTP 503: <html><body>upstream down</body></html>")


def test_client_errors_are_not_retried(server, make_obs, states) -> None:
    server.queue((401, {"error": {"message": "invalid api key", "type": "auth"}}))
    r = make(server).propose(make_obs(states["aligned"]))
    assert r.error == "server refused the request (HTTP 401: invalid api key)"
    assert len(server.requests) == 1


def test_slow_answer_is_rejected(server, clock, make_obs, states) -> None:
    def late(body):
        clock.now += 45.0
        return "vllm_tool_enum"

    server.queue(late)
    r = make(server, clock, timeout_s=30).propose(make_obs(states["camera-down"]))
    assert r.error is not None and r.error.startswith("late answer: 45.00 s > timeout 30.00 s")
    assert r.function is None


def test_malformed_tool_arguments_fail_in_the_kernel(server, make_obs, states) -> None:
    r = make(server.queue("malformed_tool_arguments")).propose(make_obs(states["aligned"]))
    assert r.error is None
    assert isinstance(r.parsed, ParseFailure) and r.parsed.code == "json-invalid"
    assert r.meta["finish_reason"] == "length"


def test_two_tool_calls_are_an_error(server, make_obs, states) -> None:
    r = make(server.queue("two_tool_calls")).propose(make_obs(states["aligned"]))
    assert r.error == "the server returned 2 tool calls; exactly one is required"
    assert json.loads(r.raw)[1]["function"]["arguments"].endswith('"INSERT"}')


def test_wrong_tool_is_an_error(server, make_obs, states) -> None:
    r = make(server.queue("wrong_tool_name")).propose(make_obs(states["aligned"]))
    assert r.error == "the server called tool 'INSERT', not 'propose_function'"


def test_tools_mode_with_arguments_is_rejected_by_the_kernel(server, make_obs, states) -> None:
    r = make(server.queue("wrong_tool_name"), mode="tools").propose(make_obs(states["aligned"]))
    assert r.error is None
    assert isinstance(r.parsed, ParseFailure) and r.parsed.code == "unexpected-arguments"


def test_server_ignoring_the_enum_is_left_to_the_gate(server, make_obs, states) -> None:
    obs = make_obs(states["camera-down"])
    r = make(server.queue("enum_ignored")).propose(obs)
    assert r.error is None and r.function == "INSERT" and "INSERT" not in obs.allowed
    assert r.meta["offered"] == ["REINITIALIZE_RANGE", "RESTART_CAMERA", "E_STOP"]


def test_no_choices_and_garbage_bodies(server, make_obs, states) -> None:
    r = make(server.queue("no_choices")).propose(make_obs(states["aligned"]))
    assert r.error == "the server returned no choices"
    server.queue((200, "<html>maintenance</html>"))
    r = make(server, max_retries=0).propose(make_obs(states["aligned"], oid=1))
    assert r.error == "the server's answer is not a chat completion (str)"
    assert r.function is None


def test_tool_mode_falls_back_to_content(server, make_obs, states) -> None:
    r = make(server.queue("llamacpp_text"), mode="tool-enum").propose(
        make_obs(states["camera-down"])
    )
    assert r.function == "RESTART_CAMERA" and r.meta["fell_back_to_content"] is True


def test_older_observation_is_refused_without_asking(server, make_obs, states) -> None:
    p = make(server.queue("vllm_tool_enum"))
    assert p.propose(make_obs(states["camera-down"], oid=5)).error is None
    r = p.propose(make_obs(states["camera-down"], oid=4))
    assert r.error == "stale observation 4: observation 5 was already posed"
    assert len(server.requests) == 1


def test_answer_arriving_after_a_newer_observation_is_stale(server, make_obs, states) -> None:
    """Observation 1's answer is held back until observation 2 has been posed and answered."""
    gate_open = threading.Event()
    first_in = threading.Event()

    def held(body):
        first_in.set()
        assert gate_open.wait(10)
        return "vllm_tool_enum"

    server.queue(held, "sglang_tool_enum")
    p = make(server)
    result = {}
    t = threading.Thread(
        target=lambda: result.setdefault("old", p.propose(make_obs(states["camera-down"], oid=1)))
    )
    t.start()
    assert first_in.wait(10)
    newer = p.propose(make_obs(states["camera-down"], oid=2))
    gate_open.set()
    t.join(10)
    assert newer.error is None and newer.function == "REINITIALIZE_RANGE"
    old = result["old"]
    assert old.observation_id == 1
    assert old.error == "stale answer: observation 2 was posed while waiting for observation 1"
    assert old.function is None


def test_replayed_completion_is_stale(server, make_obs, states) -> None:
    p = make(server.queue("vllm_tool_enum", "vllm_tool_enum"))
    assert p.propose(make_obs(states["camera-down"], oid=1)).error is None
    r = p.propose(make_obs(states["camera-down"], oid=2))
    assert r.error is not None and "already used" in r.error


def test_old_created_timestamp_is_stale(server, make_obs, states, recorded) -> None:
    body = recorded("vllm_tool_enum")["body"]
    p = make(
        server.queue((200, body)), max_clock_skew_s=60, wall_clock=lambda: body["created"] + 3600.0
    )
    r = p.propose(make_obs(states["camera-down"]))
    assert r.error is not None and r.error.startswith("stale answer: created at")


def test_fresh_answers_are_not_stale_with_a_sub_second_skew(server, make_obs, states, recorded):
    """``created`` is whole seconds: an answer made within the second of the request is fresh
    at max_clock_skew_s=0, one made the second before is not."""
    body = recorded("tfserve_text")["body"]
    created = body["created"]
    for i, frac in enumerate([0.0, 0.1, 0.5, 0.9, 0.999]):
        fresh = dict(body, id=f"fresh-{i}")
        p = make(server.queue((200, fresh)), max_clock_skew_s=0.0, check_images=False)
        p._wall = lambda frac=frac: created + frac
        r = p.propose(make_obs(states["camera-down"]))
        assert r.error is None, (frac, r.error)
    p = make(server.queue((200, dict(body, id="old"))), max_clock_skew_s=0.5)
    p._wall = lambda: created + 1.2
    r = p.propose(make_obs(states["camera-down"]))
    assert r.error == f"stale answer: created at {created}, 1 s before the request"


def test_empty_allowed_set_and_bad_frames(server, make_obs, states) -> None:
    import numpy as np

    from medvla_safety.runtime.loop import ProposerInput

    p = make(server)
    obs = ProposerInput(0, (), "go", {}, frozenset(), ("E_STOP",), "nope-v1")
    assert "empty" in (p.propose(obs).error or "")
    bad = make_obs(states["aligned"], oid=1, images=(np.zeros((3, 3, 4), dtype=np.uint8),))
    assert "bad frame" in (p.propose(bad).error or "")
    assert server.requests == []


def test_options_are_checked(server) -> None:
    from medvla_policy.errors import ProposerOptionError
    from medvla_policy.openai_compat import OpenAICompatibleProposer

    with pytest.raises(ProposerOptionError, match="mode"):
        OpenAICompatibleProposer(model="m", mode="grammar")  # type: ignore[arg-type]
    with pytest.raises(ProposerOptionError, match="timeout_s"):
        OpenAICompatibleProposer(model="m", timeout_s=0)
    with pytest.raises(ProposerOptionError, match="max_clock_skew_s"):
        OpenAICompatibleProposer(model="m", max_clock_skew_s=-1)
    with (
        httpx2.Client(transport=server.transport) as http,
        pytest.raises(ProposerOptionError, match="one of client"),
    ):
        OpenAICompatibleProposer(model="m", transport=server.transport, http_client=http)


def test_close_is_idempotent_and_fails_closed(server, make_obs, states) -> None:
    p = make(server)
    p.close()
    p.close()
    assert p.propose(make_obs(states["aligned"])).error == "proposer is closed"


def test_injected_client_is_not_closed(server, make_obs, states) -> None:
    import openai

    from medvla_policy.openai_compat import OpenAICompatibleProposer

    client = openai.OpenAI(
        api_key="k",
        base_url="http://vllm:8000/v1",
        http_client=httpx2.Client(transport=server.transport),
    )
    p = OpenAICompatibleProposer(model="m", client=client)
    server.queue("vllm_tool_enum")
    assert p.propose(make_obs(states["camera-down"])).function == "RESTART_CAMERA"
    p.close()
    server.queue("vllm_text")
    r = client.chat.completions.create(model="m", messages=[{"role": "user", "content": "x"}])
    assert r.choices[0].message.content
    client.close()


def test_missing_frame_sends_one_image(server, make_obs, states, frames) -> None:
    p = make(server.queue("vllm_tool_enum"))
    r = p.propose(make_obs(states["camera-down"], images=(None, frames[1])))
    assert r.error is None
    parts = server.requests[0]["messages"][1]["content"]
    assert [c["type"] for c in parts] == ["image_url", "text"]
    assert "camera 1: no frame" in parts[1]["text"]


@pytest.mark.parametrize("fixture", ["tfserve_reasoning_split", "vllm_reasoning_split"])
def test_triplet_is_rebuilt_from_split_reasoning(server, make_obs, states, fixture) -> None:
    r = make(server.queue(fixture), mode="text").propose(make_obs(states["camera-down"]))
    assert r.error is None and isinstance(r.parsed, Proposal), r.parsed
    assert r.function == "RESTART_CAMERA"
    assert r.parsed.think == "The camera flag is false and both frames are black."
    assert r.raw.startswith("<think>The camera flag is false")
    assert r.meta["reasoning_split"] is True


def test_split_reasoning_is_not_added_twice_or_to_json(server, make_obs, states, recorded):
    body = recorded("vllm_text")["body"]
    both = json.loads(json.dumps(body))
    both["choices"][0]["message"]["reasoning_content"] = "The model's thoughts, again."
    r = make(server.queue((200, both)), mode="text").propose(make_obs(states["camera-down"]))
    assert r.raw == body["choices"][0]["message"]["content"] and "reasoning_split" not in r.meta
    js = json.loads(json.dumps(recorded("sglang_json_schema")["body"]))
    js["choices"][0]["message"]["reasoning_content"] = "Thinking outside the JSON."
    r = make(server.queue((200, js)), mode="json-schema").propose(
        make_obs(states["camera-down"], oid=1)
    )
    assert r.parsed.format == "json" and r.function == "RESTART_CAMERA"
    assert r.meta["reasoning_chars"] == len("Thinking outside the JSON.")
    assert "reasoning_split" not in r.meta


def test_split_reasoning_without_the_triplet_is_still_rejected(server, make_obs, states, recorded):
    body = json.loads(json.dumps(recorded("tfserve_reasoning_split")["body"]))
    body["choices"][0]["message"]["content"] = "RESTART_CAMERA"
    r = make(server.queue((200, body)), mode="text").propose(make_obs(states["camera-down"]))
    assert isinstance(r.parsed, ParseFailure) and r.function is None


def test_tool_call_parsed_in_text_mode_is_the_answer(server, make_obs, states) -> None:
    r = make(server.queue("tfserve_tool_call_in_text"), mode="text").propose(
        make_obs(states["camera-down"])
    )
    assert r.error is None and r.function == "RESTART_CAMERA", (r.raw, r.parsed)
    assert r.meta["tool_call_in_mode"] == "text"


def test_propose_function_call_in_json_schema_mode_is_the_answer(server, make_obs, states):
    r = make(server.queue("vllm_tool_enum"), mode="json-schema").propose(
        make_obs(states["camera-down"])
    )
    assert r.error is None and r.parsed.format == "json" and r.function == "RESTART_CAMERA"
    assert r.meta["tool_call_in_mode"] == "json-schema"


def test_server_dropping_the_images_fails_closed(server, make_obs, states, frames) -> None:
    """A VLM folder served text-only (transformers serve without the processor) reports the
    same prompt tokens with and without the images: every decision with images fails."""
    p = make(server.queue("tfserve_images_dropped", "tfserve_images_dropped_no_images"))
    r = p.propose(make_obs(states["camera-down"], oid=1, images=frames))
    assert r.error is not None and r.error.startswith(
        "the server ignores the images: 1217 prompt tokens with them, 1217 without"
    )
    assert r.function is None and p.images_read is False
    probe = server.requests[1]
    assert probe["max_tokens"] == 1
    assert [c["type"] for c in probe["messages"][1]["content"]] == ["text"]
    assert probe["messages"][1]["content"][0] == server.requests[0]["messages"][1]["content"][2]
    again = p.propose(make_obs(states["camera-down"], oid=2, images=frames))
    assert again.error == r.error and len(server.requests) == 2
    server.queue("vllm_text")
    blind_ok = p.propose(make_obs(states["camera-down"], oid=3))
    assert blind_ok.error is None and blind_ok.meta["images_sent"] == 0


def test_server_reading_the_images_is_checked_once(server, make_obs, states, frames) -> None:
    p = make(server.queue("tfserve_text", "tfserve_text_no_images", "vllm_text"), mode="text")
    r = p.propose(make_obs(states["camera-down"], oid=1, images=frames))
    assert r.error is None and p.images_read is True
    assert r.meta["image_check"] == {"with_images": 1233, "without_images": 1217}
    r = p.propose(make_obs(states["camera-down"], oid=2, images=frames))
    assert r.error is None and "image_check" not in r.meta and len(server.requests) == 3


def test_image_check_undecided_does_not_block(server, make_obs, states, frames, recorded):
    body = json.loads(json.dumps(recorded("vllm_text")["body"]))
    del body["usage"]
    p = make(server.queue((200, body)), mode="text")
    r = p.propose(make_obs(states["camera-down"], oid=1, images=frames))
    assert r.error is None and p.images_read is None and len(server.requests) == 1
    assert r.meta["image_check"] == {"skipped": "the server reports no prompt tokens"}
    server.queue("llamacpp_text", (400, {"detail": "boom"}))
    r = p.propose(make_obs(states["camera-down"], oid=2, images=frames))
    assert r.error is None and p.images_read is None
    assert str(r.meta["image_check"]["skipped"]).startswith("the probe without images failed")
    p = make(server.queue("vllm_text"), mode="text", check_images=False)
    r = p.propose(make_obs(states["camera-down"], oid=3, images=frames))
    assert r.error is None and "image_check" not in r.meta
