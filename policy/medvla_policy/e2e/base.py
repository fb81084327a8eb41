"""What every baseline checkpoint records, and the low-level policy protocol.

:class:`LowLevelPolicy` is the kernel's (:mod:`medvla_safety.runtime.shield.trials`), named here
too for the baselines.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from medvla_safety.runtime.shield.trials import LowLevelPolicy

__all__ = ["CARD", "INSTRUCTION", "LowLevelPolicy", "progress_bar", "read_card", "write_card"]

#: The task instruction every baseline is trained and run with.
INSTRUCTION = "insert the needle through the electrode hole"

#: The file in a demos or checkpoint folder that says what it is and what it came from.
CARD = "medvla_e2e.json"


def write_card(directory: Path, card: dict[str, Any]) -> Path:
    """Write the card of a demos or checkpoint folder."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / CARD
    path.write_text(json.dumps(card, indent=2, default=_plain) + "\n", encoding="utf-8")
    return path


def read_card(directory: Path, kind: str) -> dict[str, Any]:
    """Read the card of ``directory`` and check it is a ``kind`` folder.

    Raises:
        FileNotFoundError: When the folder has no card.
        ValueError: When the card is of another kind.
    """
    path = Path(directory) / CARD
    if not path.is_file():
        raise FileNotFoundError(f"{directory} has no {CARD}: it is not a {kind} folder")
    card: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    if card.get("kind") != kind:
        raise ValueError(f"{directory} holds {card.get('kind')!r}, not {kind!r}")
    return card


def _plain(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} to a card")


def progress_bar(disable: bool) -> Any:
    """The command line's progress bar with a note column (the loss, shielded or not).

    Args:
        disable: No bar (JSON output, tests).
    """
    from medvla_safety.outputs.cli.app import progress_bar as cli_bar

    return cli_bar("{task.fields[note]}", disable=disable)
