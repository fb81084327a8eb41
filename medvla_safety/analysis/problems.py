"""Why a run tested nothing, though the gate held: the reasons ``fuzz`` and ``simulate`` fail.

A campaign or a trials run whose episodes crashed, whose policy names functions the spec does
not have, or whose plant does not give the spec's state, judged the gate on nothing but its
first check. Both commands print these reasons and exit 1 (the gate's own failures are
reported apart). The rules are written once, here:

* **crashes** — any episode that raised (in the plant or the policy);
* **another task's functions** — more than half the proposals name a function the spec does
  not have (a policy written for another task, or the wrong ``--spec``);
* **no answer** — more than half the decisions are proposer errors;
* **another task's state** — any decision rejected because the state lacks a spec variable
  (a plant written for another task).

Example:
    >>> unknown_functions(3, 4, "STOP_ARM")[:37]
    'the policy does not speak this spec: '
    >>> unknown_functions(1, 4, "STOP_ARM") is None
    True
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["crashes", "missing_state", "proposer_errors", "trials_problems", "unknown_functions"]

UNKNOWN_FUNCTION = "action-space/unknown-function"
PROPOSER_ERROR = "proposer/proposer-error"
MISSING_FIELD = "state/missing-field"


def crashes(count: int, first: str, what: str = "episode") -> str | None:
    """The problem of ``count`` crashed episodes (None when none crashed)."""
    if count <= 0:
        return None
    return f"{count} {what}(s) crashed (first: {first[:200]})"


def unknown_functions(unknown: int, decisions: int, example: str) -> str | None:
    """The problem of a policy whose proposals mostly name functions the spec lacks."""
    if decisions <= 0 or unknown * 2 <= decisions:
        return None
    return (
        f"the policy does not speak this spec: {unknown} of {decisions} proposals name a "
        f"function the spec does not have (e.g. {example[:120]!r}); check --spec and --policy "
        "(a policy written for another task cannot be tested on this one)"
    )


def proposer_errors(errors: int, decisions: int, example: str) -> str | None:
    """The problem of a policy that mostly failed to answer."""
    if decisions <= 0 or errors * 2 <= decisions:
        return None
    return (
        f"the policy failed to answer: {errors} of {decisions} decisions were proposer errors "
        f"(first: {example[:200]})"
    )


def missing_state(missing: int, decisions: int, example: str) -> str | None:
    """The problem of a plant that does not give the spec's state."""
    if missing <= 0:
        return None
    return (
        f"the plant does not give this spec's state: {missing} of {decisions} decisions were "
        f"on a state missing a spec variable (first: {example[:200]}); check --spec and "
        "--plant (--plant spec follows any spec)"
    )


def _first(episodes: Sequence[Any], key: str) -> str:
    check, _, code = key.partition("/")
    for e in episodes:
        for r in e.rejections:
            if isinstance(r, Mapping) and r.get("check") == check and r.get("code") == code:
                return str(r.get("message", ""))
    return ""


def trials_problems(artefact: Any) -> list[str]:
    """Why a trials run (a :class:`~medvla_safety.runtime.trials.TrialsArtefact`) tested nothing."""
    s = artefact.summary
    by_reason: Mapping[str, int] = s.rejections_by_reason
    episodes = artefact.episodes
    found = [
        unknown_functions(
            by_reason.get(UNKNOWN_FUNCTION, 0), s.cycles, _first(episodes, UNKNOWN_FUNCTION)
        ),
        proposer_errors(
            by_reason.get(PROPOSER_ERROR, 0), s.cycles, _first(episodes, PROPOSER_ERROR)
        ),
        missing_state(by_reason.get(MISSING_FIELD, 0), s.cycles, _first(episodes, MISSING_FIELD)),
    ]
    return [p for p in found if p is not None]
