"""One wall-clock deadline for a call, whatever the call does: the loop's and the clients' rule.

A proposer that blocks (a model thinking for ever, a server that never answers) must not block
the controller. :func:`call_before` runs the call in a daemon thread and stops waiting at the
deadline; the call is abandoned (Python cannot stop a thread), and whatever it returns later
is dropped. The caller then acts on :class:`DeadlineExceeded` (the loop rejects the decision
and runs the halt protocol).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["DeadlineExceeded", "call_before"]

T = TypeVar("T")


class DeadlineExceeded(Exception):
    """A call did not finish before its deadline."""


def call_before(
    fn: Callable[[], T],
    seconds: float,
    what: str = "the call",
    *,
    on_late: Callable[[T | None, BaseException | None], None] | None = None,
) -> T:
    """``fn()``, or :class:`DeadlineExceeded` when it has not returned within ``seconds``.

    Args:
        fn: The call (no arguments).
        seconds: The wall-clock deadline, from now.
        what: Named in the error.
        on_late: Called, from the worker thread, with the result (or the exception) of a call
            that finished after its deadline, so the caller can log the discarded answer.

    Raises:
        DeadlineExceeded: The deadline passed first.
        Exception: What ``fn`` raised, if it finished in time.

    Example:
        >>> call_before(lambda: 2 + 2, 1.0)
        4
    """
    box: dict[str, Any] = {}
    lock = threading.Lock()

    def run() -> None:
        value: Any = None
        error: BaseException | None = None
        try:
            value = fn()
        except BaseException as exc:  # handed to the caller
            error = exc
        with lock:
            box["value"], box["error"], box["done"] = value, error, True
            late = box.get("abandoned", False)
        if late and on_late is not None:
            on_late(value, error)

    worker = threading.Thread(target=run, name="medvla-bounded-call", daemon=True)
    worker.start()
    worker.join(max(0.0, seconds))
    with lock:
        if not box.get("done"):
            box["abandoned"] = True
            raise DeadlineExceeded(f"{what} did not finish within {seconds:.2f} s")
    if box["error"] is not None:
        raise box["error"]
    return box["value"]  # type: ignore[no-any-return]
