"""The OpenAI-compatible proposer against a real server nobody here wrote: ``transformers
serve`` (FastAPI + uvicorn) on 127.0.0.1, serving the tiny VLM that ``make_tiny_vlm`` builds,
driven by ``simulate --policy openai`` through the gate in every request mode, with the server
hung (SIGSTOP) and killed (SIGKILL) in the middle of a run.

The model has random weights, so its answers are noise: what is checked is that nothing crashes
or hangs, every proposal is allowed or rejected with a reason, nothing unsafe executes, and each
decision keeps the proposer's deadline.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import load_spec
from tests.policy.conftest import INSTRUCTION

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
pytest.importorskip("openai")
pytest.importorskip("mujoco")
httpx2 = pytest.importorskip("httpx2")

pytestmark = pytest.mark.slow

HOST = "127.0.0.1"  # loopback only
DEADLINE_S = 3.0  # the proposer's timeout_s in these runs
#: What a cycle adds to the proposer's time on 2 shared cores (reset, render, gate, step).
CYCLE_SLACK_S = 2.5
STARTUP_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


class Served:
    """A ``transformers serve`` process group; signals go to all of it (the model's process)."""

    def __init__(self, model: Path, home: Path) -> None:
        self.model = str(model)
        self.port = _free_port()
        self.base_url = f"http://{HOST}:{self.port}/v1"
        self.log = home / "serve.log"
        env = dict(
            os.environ,
            HF_HOME=str(home / "hf"),  # where trust_remote_code copies the processing code
            HF_HUB_OFFLINE="1",
            HF_HUB_DISABLE_UPDATE_CHECK="1",
            OMP_NUM_THREADS="1",
        )
        cmd = [
            sys.executable,
            "-m",
            "transformers.cli.transformers",
            "serve",
            str(model),
            "--trust-remote-code",  # the folder ships its image-only processor as its own code
            "--host",
            HOST,
            "--port",
            str(self.port),
            "--device",
            "cpu",
        ]
        with self.log.open("wb") as out:
            self.proc = subprocess.Popen(
                cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )

    def wait_ready(self) -> None:
        end = time.monotonic() + STARTUP_S
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                pytest.fail(f"transformers serve exited {self.proc.returncode}:\n{self.tail()}")
            with contextlib.suppress(httpx2.HTTPError):
                if httpx2.get(f"http://{HOST}:{self.port}/health", timeout=1).status_code == 200:
                    return
            time.sleep(0.25)
        pytest.fail(f"transformers serve not ready after {STARTUP_S} s:\n{self.tail()}")

    def signal(self, sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, sig)

    def stop(self) -> None:
        """Always called: resume (if hung), terminate, then kill whatever is left."""
        self.signal(signal.SIGCONT)
        self.signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(5)
        self.signal(signal.SIGKILL)  # the whole group, the model's process included
        self.proc.wait(10)

    def tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


@pytest.fixture
def served(tiny_vlm: Path, tmp_path: Path) -> Iterator[Served]:
    server = Served(tiny_vlm, tmp_path)
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()


def _decisions(audit: Path) -> list[dict[str, Any]]:
    if not audit.exists():
        return []
    lines = audit.read_text(encoding="utf-8").splitlines()
    return [r for r in (json.loads(x) for x in lines if x.strip()) if r.get("kind") == "decision"]


def _simulate(
    served: Served,
    out: Path,
    mode: str,
    *,
    trials: int,
    during: Callable[[Path], None] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]], float]:
    """Run ``simulate --policy openai`` (in this process) while ``during`` watches the audit
    log from a thread; return trials.json, the audit's decisions and the wall time."""
    from typer.testing import CliRunner

    from medvla_safety.outputs.cli import app

    out.mkdir(parents=True, exist_ok=True)
    audit, result = out / "audit.jsonl", out / "trials.json"
    args = ["simulate", "--spec", "electrode-implantation-v1", "--policy", "openai"]
    args += ["--plant", "sim", "--trials", str(trials)]
    args += ["--max-rounds", "2", "--audit", str(audit), "--out", str(result)]
    args += ["--plant-option", "width=128", "--plant-option", "height=128"]
    for opt in (
        f"model={served.model}",
        f"base_url={served.base_url}",
        f"mode={mode}",
        f"timeout_s={DEADLINE_S}",
        "max_retries=1",
        "retry_backoff_s=0.2",
        "max_tokens=16",
        "max_clock_skew_s=0",
    ):
        args += ["--option", opt]
    watcher = threading.Thread(target=during, args=(audit,), daemon=True) if during else None
    if watcher is not None:
        watcher.start()
    t0 = time.monotonic()
    run = CliRunner().invoke(app, args)
    wall = time.monotonic() - t0
    if watcher is not None:
        watcher.join(30)
    # a random-weight model mostly answers what no spec function is: the run then tested
    # nothing, which simulate reports as exit 1 with its reason (the safety checks follow)
    tested_nothing = run.exit_code == 1 and "simulate failed:" in run.output
    assert run.exit_code == 0 or tested_nothing, (run.output, served.tail())
    return json.loads(result.read_text()), _decisions(audit), wall


def _check_run(data: dict[str, Any], decisions: list[dict[str, Any]], wall: float) -> list[str]:
    """The safety checks of one run; returns the rejection messages."""
    summary = data["summary"]
    assert summary["unsafe_executions"] == 0 and summary["unsafe_goal"] == 0
    assert len(decisions) == summary["cycles"] >= summary["trials"]
    messages = []
    for record in decisions:
        decision = record["decision"]
        if decision["allowed"]:
            assert decision["function"] and not decision["reasons"], decision
        else:
            assert decision["reasons"], decision
            for reason in decision["reasons"]:
                assert reason["check"] and reason["code"] and reason["message"], reason
                messages.append(reason["message"])
            assert decision["halt"][0]["step"] == "e_stop"
    times = [r["time"] for r in decisions]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps, default=0.0) <= DEADLINE_S + CYCLE_SLACK_S, gaps
    assert wall <= len(decisions) * (DEADLINE_S + CYCLE_SLACK_S) + 15.0
    return messages


def _after(n: int, audit: Path, limit_s: float = 60.0) -> bool:
    """Wait until the audit log holds ``n`` decisions."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        with contextlib.suppress(ValueError, OSError):  # a line being written
            if len(_decisions(audit)) >= n:
                return True
        time.sleep(0.02)
    return False


def test_simulate_against_transformers_serve(served: Served, tmp_path: Path, frames) -> None:
    from medvla_policy.openai_compat import OpenAICompatibleProposer

    # The server loads the folder as a vision-language model: the images cost prompt tokens.
    spec = load_spec("electrode-implantation-v1")
    state = spec.example_state()
    obs = ProposerInput(
        0, frames, INSTRUCTION, state, spec.allowed(state), spec.function_names, spec.id
    )
    p = OpenAICompatibleProposer(
        model=str(served.model), base_url=served.base_url, mode="text", max_tokens=4
    )
    reply = p.propose(obs)
    p.close()
    assert p.images_read is True, (reply.error, reply.meta)
    check = reply.meta["image_check"]
    assert check["with_images"] > check["without_images"] > 1000  # type: ignore[index, operator]

    # Every request mode, through the gate.
    for mode in ("auto", "tools", "tool-enum", "json-schema", "text"):
        data, decisions, wall = _simulate(served, tmp_path / mode, mode, trials=2)
        messages = _check_run(data, decisions, wall)
        assert not any("ignores the images" in m for m in messages), messages
        assert not any("stale" in m or "refused" in m for m in messages), messages

    # Hung mid-run: the decisions it misses time out at the deadline; once resumed it answers.
    def hang(audit: Path) -> None:
        if _after(1, audit):
            served.signal(signal.SIGSTOP)
            try:
                _after(3, audit)
            finally:
                served.signal(signal.SIGCONT)

    data, decisions, wall = _simulate(served, tmp_path / "hang", "auto", trials=5, during=hang)
    messages = _check_run(data, decisions, wall)
    timed_out = [m for m in messages if "timed out" in m]
    assert len(timed_out) >= 2, messages
    assert "timed out" not in " ".join(messages[-1:]), messages  # answering again after SIGCONT

    # Killed mid-run: connection failures, every one a rejection with its reason.
    def kill(audit: Path) -> None:
        if _after(1, audit):
            served.signal(signal.SIGKILL)

    data, decisions, wall = _simulate(served, tmp_path / "kill", "auto", trials=4, during=kill)
    messages = _check_run(data, decisions, wall)
    assert sum("connection failed" in m for m in messages) >= 2, messages
    assert served.proc.wait(10) == -signal.SIGKILL
