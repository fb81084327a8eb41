"""The LLM agents through the OpenAI-compatible client, on recorded server responses."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest

from tests.policy.data.conftest import make

pytest.importorskip("openai")
httpx2 = pytest.importorskip("httpx2")

RECORDED = json.loads(
    (Path(__file__).parents[1] / "fixtures" / "datagen" / "agent_server.json").read_text()
)


class Server:
    """Serves the recorded answers: the model list, instructions, and one tool-call triplet."""

    def __init__(self) -> None:
        self.requests: list[dict[str, Any]] = []
        self.human = itertools.cycle(RECORDED["human"])
        self.ids = itertools.count()
        self.transport = httpx2.MockTransport(self.handle)

    def handle(self, request: Any) -> Any:
        if request.url.path.endswith("/models"):
            return httpx2.Response(200, json=RECORDED["models"])
        body = json.loads(request.content)
        self.requests.append(body)
        n = next(self.ids)
        if "tools" in body:
            answer = json.loads(json.dumps(RECORDED["robot"]))
            answer["id"] = f"chatcmpl-datagen-{n}"
            return httpx2.Response(200, json=answer)
        text = next(self.human)
        return httpx2.Response(
            200,
            json={
                "id": f"chatcmpl-human-{n}",
                "object": "chat.completion",
                "created": 1752148123,
                "model": RECORDED["models"]["data"][0]["id"],
                "choices": [
                    {
                        "index": 0,
                        "finish_reason": "stop",
                        "message": {"role": "assistant", "content": text},
                    }
                ],
            },
        )


def test_llm_agents_write_instructions_and_triplets_that_are_verified(
    tmp_path: Path, embedder: Any
) -> None:
    from medvla_policy.data import Stages

    server = Server()
    result = make(
        tmp_path / "llm",
        embedder,
        samples=7,
        stages=Stages(embedder=embedder, transport=server.transport),
        agent_server="http://agents.test/v1",
        agent_model=RECORDED["models"]["data"][0]["id"],
    )
    c = result.summary.counts
    # the recorded model always answers E_STOP: the verifier keeps it only where it is right
    assert c.accepted == 1 and c.rejected == 6
    assert c.rejected_by_level == {"constraint": 6}
    human = [r for r in server.requests if "tools" not in r]
    robot = [r for r in server.requests if "tools" in r]
    assert len(human) == 7 and len(robot) == 7
    # the Robot Agent saw both camera views
    images = [p for p in robot[0]["messages"][1]["content"] if p["type"] == "image_url"]
    assert len(images) == 2
    assert result.summary.agents == {
        "base_url": "http://agents.test/v1",
        "model": RECORDED["models"]["data"][0]["id"],
    }
    import datasets

    row = datasets.load_from_disk(str(result.out / "dataset"))["train"][0]
    assert row["instruction"] in RECORDED["human"]
    assert row["function"] == row["label"] == "E_STOP"


def test_a_server_that_does_not_serve_the_model_is_refused(tmp_path: Path, embedder: Any) -> None:
    from medvla_policy.data import DatagenError, Stages

    server = Server()
    with pytest.raises(DatagenError, match="does not serve 'other-model'"):
        make(
            tmp_path / "x",
            embedder,
            samples=7,
            stages=Stages(embedder=embedder, transport=server.transport),
            agent_server="http://agents.test/v1",
            agent_model="other-model",
        )
    assert not (tmp_path / "x").exists()
