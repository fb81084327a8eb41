"""Whether a report is of the MedVLA paper's own task, whose figures stand beside the paper's."""

from __future__ import annotations

import re
from typing import Final

__all__ = ["is_paper_task"]

_PAPER_TASK: Final = re.compile(r"electrode-implantation-v\d+")


def is_paper_task(spec_id: str | None) -> bool:
    """True for the MedVLA paper's own task, whose report sets its figures beside the paper's.

    The paper's Table II, its closed-loop figures, its seven-function columns and the
    needle–hole reference lines belong to the electrode implantation task
    (``electrode-implantation-vN``); a report of any other spec shows none of them.

    Example:
        >>> is_paper_task("electrode-implantation-v1"), is_paper_task("drug-injection-v1")
        (True, False)
    """
    return spec_id is not None and _PAPER_TASK.fullmatch(spec_id) is not None
