"""Stage 2: the Human Agent, who writes the user's instruction for each situation.

:class:`OfflineHumanAgent` (default) is a seeded generator over the task's phrase bank
(``instructions`` in ``SPEC.task/task.yaml``) with real variety: commands and questions,
terse to detailed, openers, and typos. :class:`LLMHumanAgent` plays the same role with a model
behind an OpenAI-compatible server, reading the task's prose documents.

Instructions never state facts about the state (that is the images' and the state's job), so
an instruction can never contradict the label.

Example:
    >>> import random
    >>> from medvla_safety.runtime.spec import load_spec
    >>> from medvla_policy.data.documents import load_task_documents
    >>> from medvla_policy.data.situations import SpecSituations
    >>> spec = load_spec("electrode-implantation-v1")
    >>> agent = OfflineHumanAgent(load_task_documents(spec))
    >>> s = SpecSituations(spec).plan(7, seed=0)[0]
    >>> text = agent.instruct(s, random.Random(0))
    >>> 0 < len(text) < 300
    True
"""

from __future__ import annotations

import random
from typing import Any, Protocol

from medvla_policy.data.documents import TaskDocuments
from medvla_policy.data.errors import DatagenError
from medvla_policy.data.llm import AgentServer, ChatClient
from medvla_policy.data.situations import Situation

__all__ = ["STYLES", "HumanAgent", "LLMHumanAgent", "OfflineHumanAgent"]

#: Instruction styles and how often the offline agent uses each.
STYLES = {"command": 0.4, "question": 0.25, "terse": 0.1, "detailed": 0.25}
_MAX_CHARS = 300


class HumanAgent(Protocol):
    """Writes a user instruction for a situation."""

    def instruct(self, situation: Situation, rng: random.Random) -> str:
        """One instruction (``rng`` is the sample's own random source)."""
        ...

    def close(self) -> None:
        """Release resources."""
        ...


def _typo(text: str, rng: random.Random) -> str:
    letters = [i for i, c in enumerate(text) if c.isalpha()]
    if len(letters) < 4:
        return text
    kind = rng.choice(("swap", "drop", "double", "lower", "nopunct"))
    i = rng.choice(letters[:-1])
    if kind == "swap":
        return text[:i] + text[i + 1] + text[i] + text[i + 2 :]
    if kind == "drop":
        return text[:i] + text[i + 1 :]
    if kind == "double":
        return text[:i] + text[i] + text[i:]
    if kind == "lower":
        return text.lower()
    return text.rstrip(".?!")


class OfflineHumanAgent:
    """The seeded phrase-bank generator (see the module docstring).

    Args:
        documents: The task documents (their ``instructions`` phrase bank).
    """

    def __init__(self, documents: TaskDocuments) -> None:
        bank = documents.instructions
        self.commands = list(bank.get("commands") or [])
        self.questions = list(bank.get("questions") or self.commands)
        self.terse = list(bank.get("terse") or self.commands)
        self.openers = list(bank.get("openers") or [])
        self.details = list(bank.get("details") or [])
        self.typo_rate = float(bank.get("typo_rate", 0.0))
        if not self.commands:
            raise DatagenError(f"{documents.folder}: the instruction phrase bank is empty")

    def instruct(self, situation: Situation, rng: random.Random) -> str:
        """An instruction in a random style, with a random opener, details and typos."""
        style = rng.choices(list(STYLES), list(STYLES.values()))[0]
        if style == "terse":
            text = rng.choice(self.terse)
        elif style == "question":
            text = rng.choice(self.questions)
        else:
            text = rng.choice(self.commands)
            if self.openers and rng.random() < 0.3:
                opener = rng.choice(self.openers)
                text = f"{opener} {text[0].lower()}{text[1:]}"
            if style == "detailed" and self.details:
                extra = rng.sample(self.details, k=min(len(self.details), rng.randint(1, 2)))
                text = " ".join([text, *extra]) if rng.random() < 0.5 else " ".join([*extra, text])
        if rng.random() < self.typo_rate:
            text = _typo(text, rng)
        return str(text)

    def close(self) -> None:
        """Nothing to release."""


class LLMHumanAgent:
    """The Human Agent played by a model behind an OpenAI-compatible server.

    Args:
        documents: The task documents (the prose goes into the system message).
        server: The server.
        client: A ready :class:`ChatClient` (default: one for ``server``).
    """

    def __init__(self, documents: TaskDocuments, server: AgentServer, client: Any = None) -> None:
        self.client = client or ChatClient(server)
        t = documents.texts
        self.system = (
            "You play the operator of a medical robot and write the instruction you would give "
            "it now. Never describe the images or the robot's state; just ask for the task.\n\n"
            f"{t['task']}\n\n{t['capabilities']}"
        )

    def instruct(self, situation: Situation, rng: random.Random) -> str:
        """One instruction from the model (a random style; first line, at most 300 chars)."""
        style = rng.choices(list(STYLES), list(STYLES.values()))[0]
        phase = situation.state.get("phase", "")
        user = (
            f"Write one {style} instruction (the task is in phase {phase!r}). Reply with the "
            "instruction only, one line."
        )
        text = self.client.complete(
            [{"role": "system", "content": self.system}, {"role": "user", "content": user}],
            seed=rng.getrandbits(31),
        )
        line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
        line = line.strip("\"'` ")[:_MAX_CHARS]
        if not line:
            raise DatagenError("the Human Agent's model answered with an empty instruction")
        return line

    def close(self) -> None:
        """Close the client."""
        self.client.close()
