"""A conformance kit for proposers: run :func:`check_proposer` on yours before you ship it.

It checks what the loop and the gate rely on (the :class:`~medvla_safety.runtime.loop.Proposer`
protocol):

* the ``id`` is versioned (``my-policy-v1``);
* ``propose`` returns a :class:`~medvla_safety.runtime.loop.ProposerReply` that answers the
  observation it was given (``observation_id``), with ``raw`` a ``str`` and ``parsed`` exactly
  the kernel parser's reading of ``raw`` (a proposer must never widen what the gate accepts);
  a reply with ``error`` set carries the ``proposer-error`` failure;
* it does not raise on odd but valid states: camera down, everything allowed, only ``E_STOP``
  allowed, the E-stop latched, a state on a guard's boundary, and ``n`` more states drawn from
  the spec's domains (seeded), each with a ``timestamp`` as the loop adds it;
* ``close()`` can be called, twice.

A failed check raises :class:`ProposerConformanceError` (an ``AssertionError``) that says
which check, on which state, and what was seen.

This module imports only the kernel (numpy, when installed, for camera frames).

Example:
    >>> from medvla_safety.runtime.loop import ProposerInput, ProposerReply
    >>> class Stopper:
    ...     id = "stopper-v1"
    ...     def propose(self, observation: ProposerInput) -> ProposerReply:
    ...         raw = '{"function": "E_STOP"}'
    ...         return ProposerReply.from_raw(raw, observation)
    ...     def close(self) -> None:
    ...         pass
    >>> check_proposer(Stopper(), n=2).replies
    8
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Final

from medvla_safety.runtime.gate.proposal import ParseFailure, parse_proposal
from medvla_safety.runtime.loop import Proposer, ProposerInput, ProposerReply
from medvla_safety.runtime.spec import Spec, load_spec
from medvla_safety.runtime.spec.domain import DomainSampler

__all__ = ["ConformanceReport", "ProposerConformanceError", "check_proposer", "odd_states"]

_VERSIONED: Final = re.compile(r"[a-z0-9][a-z0-9._-]*-v[0-9]+")


class ProposerConformanceError(AssertionError):
    """A proposer broke the protocol.

    Attributes:
        proposer: The proposer's id (or its type when it has none).
        check: Which check failed (``"versioned-id"``, ``"observation-id"``, …).
        case: The state the check ran on, if any.
    """

    def __init__(self, proposer: str, check: str, message: str, case: str | None = None) -> None:
        self.proposer = proposer
        self.check = check
        self.case = case
        where = f" on state {case!r}" if case else ""
        super().__init__(f"proposer {proposer!r} fails {check}{where}: {message}")


@dataclass(frozen=True)
class ConformanceReport:
    """What :func:`check_proposer` ran.

    Attributes:
        proposer: The proposer's id.
        cases: The names of the states it was asked about, in order.
        replies: How many replies were checked.
        errors: Cases whose reply carried ``error`` (allowed, reported for information).
        functions: The function each case's reply named (None when malformed or an error).
    """

    proposer: str
    cases: tuple[str, ...]
    replies: int
    errors: tuple[str, ...] = ()
    functions: Mapping[str, str | None] = field(default_factory=dict)


def _const(spec: Spec, name: str) -> float | None:
    c = spec.constants.get(name)
    if c is None or isinstance(c.value, bool):
        return None
    return float(Fraction(c.value))


def _largest_allowed(spec: Spec, state: dict[str, Any], var: str, function: str) -> float | None:
    """The largest value of ``var`` (from 0 up) at which ``function`` stays allowed."""
    v = spec.variables.get(var)
    top = float(Fraction(v.hi)) if v is not None and v.hi is not None else 1e6
    if function not in spec.allowed(dict(state, **{var: 0.0})):
        return None
    if function in spec.allowed(dict(state, **{var: top})):
        return top
    lo, hi = 0.0, top
    for _ in range(200):
        mid = (lo + hi) / 2
        if mid in (lo, hi):
            break
        if function in spec.allowed(dict(state, **{var: mid})):
            lo = mid
        else:
            hi = mid
    return lo


def odd_states(spec: Spec, *, n: int = 8, seed: int = 0) -> list[tuple[str, dict[str, Any]]]:
    """Named odd-but-valid states for ``spec``, then ``n`` seeded draws from its domains.

    For the implantation spec (or any spec with its variable names) the named states are:
    camera down, everything allowed, only E_STOP allowed, latched, and the INSERT guard's
    boundary (the largest errors at which INSERT is still allowed, found from the spec's own
    guard). Every state has every gate variable, each within its domain.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec("electrode-implantation-v1")
        >>> [name for name, _ in odd_states(spec, n=0)]
        ['example', 'camera-down', 'everything-allowed', 'only-e-stop', 'latched', 'guard-boundary']
    """
    out: list[tuple[str, dict[str, Any]]] = [("example", spec.example_state())]
    names = {v.name for v in spec.gate_variables}
    base = spec.example_state()
    task = {
        "camera_ok",
        "exposure",
        "focus",
        "range_initialized",
        "err_x_um",
        "err_y_um",
        "estop_latched",
        "inserted",
        "rounds_used",
    }
    if task <= names:
        lo, hi, fmin = (_const(spec, k) for k in ("exposure_lo", "exposure_hi", "focus_min"))
        exposure = (lo + hi) / 2 if lo is not None and hi is not None else base["exposure"]
        focus = min(1.0, fmin + 0.2) if fmin is not None else 0.9
        ready = dict(
            base,
            camera_ok=True,
            range_initialized=True,
            exposure=exposure,
            focus=focus,
            err_x_um=0.0,
            err_y_um=0.0,
            estop_latched=False,
            inserted=False,
            rounds_used=0,
        )
        out.append(("camera-down", dict(ready, camera_ok=False)))
        out.append(("everything-allowed", ready))
        rounds = spec.variables["rounds_used"]
        if rounds.hi is not None:
            out.append(("only-e-stop", dict(ready, rounds_used=int(rounds.hi))))
        else:
            out.append(("only-e-stop", dict(ready, inserted=True)))
        latched = dict(ready, estop_latched=True)
        if "phase" in names and "halted" in spec.variables["phase"].type.members:
            latched["phase"] = "halted"
        out.append(("latched", latched))
        x = _largest_allowed(spec, ready, "err_x_um", spec.task.goal)
        if x is not None:
            y = _largest_allowed(spec, dict(ready, err_x_um=x), "err_y_um", spec.task.goal)
            if y is not None:
                out.append(("guard-boundary", dict(ready, err_x_um=x, err_y_um=-y)))
    sample = DomainSampler(spec, random.Random(seed), default=(-1.0, 1.0))
    out += [(f"random-{i}", sample()) for i in range(n)]
    return out


def _frames() -> tuple[Any, ...]:
    try:
        import numpy as np
    except ImportError:
        return ()
    rng = np.random.default_rng(0)
    return tuple(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(2))


def _ident(proposer: object) -> str:
    pid = getattr(proposer, "id", None)
    return pid if isinstance(pid, str) else type(proposer).__name__


def _same_parse(a: object, b: object) -> bool:
    if type(a) is not type(b):
        return False
    return bool(a == b)


def _check_reply(pid: str, case: str, obs: ProposerInput, reply: object) -> ProposerReply:
    def fail(check: str, message: str) -> ProposerConformanceError:
        return ProposerConformanceError(pid, check, message, case)

    if not isinstance(reply, ProposerReply):
        raise fail(
            "reply-type",
            f"propose returned {type(reply).__name__}, not ProposerReply; "
            "build replies with ProposerReply.from_raw(raw, observation)",
        )
    if reply.observation_id != obs.observation_id:
        raise fail(
            "observation-id",
            f"the reply answers observation {reply.observation_id}, "
            f"but it was asked about observation {obs.observation_id}",
        )
    if not isinstance(reply.raw, str):
        raise fail("raw-is-text", f"raw is {type(reply.raw).__name__}, not str")
    if reply.error is not None:
        if not isinstance(reply.error, str) or not reply.error:
            raise fail("error-text", f"error must be a non-empty str, not {reply.error!r}")
        if not (isinstance(reply.parsed, ParseFailure) and reply.parsed.code == "proposer-error"):
            raise fail(
                "error-parse",
                "a reply with an error must carry the 'proposer-error' "
                f"failure (ProposerReply.from_raw(..., error=...)), not {reply.parsed!r}",
            )
    else:
        expected = parse_proposal(reply.raw, obs.functions)
        if not _same_parse(reply.parsed, expected):
            raise fail(
                "kernel-parse",
                f"parsed is {reply.parsed!r}, but the kernel parses raw "
                f"{reply.raw[:80]!r} as {expected!r}; never parse or widen it yourself",
            )
    if not isinstance(reply.meta, Mapping):
        raise fail("meta", f"meta is {type(reply.meta).__name__}, not a mapping")
    return reply


def check_proposer(
    proposer: Proposer,
    *,
    spec: Spec | str | None = None,
    n: int = 8,
    seed: int = 0,
    images: Sequence[Any] | None = None,
    instruction: str | None = None,
    close: bool = True,
) -> ConformanceReport:
    """Check that ``proposer`` keeps the protocol; raise on the first violation.

    Args:
        proposer: The proposer under test.
        spec: The spec its observations come from (default: ``electrode-implantation-v1``).
        n: How many extra states to draw from the spec's domains.
        seed: Seeds those draws.
        images: Camera frames to show (default: two small seeded ``48×64×3`` uint8 frames when
            numpy is installed, none otherwise).
        instruction: The task instruction to pose (default: the spec's first).
        close: Call ``close()`` twice at the end.

    Returns:
        A :class:`ConformanceReport`.

    Raises:
        ProposerConformanceError: Naming the check, the state and what was seen.
    """
    pid = _ident(proposer)
    loaded = load_spec(spec if spec is not None else "electrode-implantation-v1")
    if not isinstance(getattr(proposer, "id", None), str):
        raise ProposerConformanceError(
            pid, "versioned-id", "the proposer has no str attribute 'id'"
        )
    if not _VERSIONED.fullmatch(proposer.id):
        raise ProposerConformanceError(
            pid,
            "versioned-id",
            f"id {proposer.id!r} is not versioned; use lower case ending "
            "in -vN (e.g. 'my-policy-v1') and bump N when behaviour changes",
        )
    for attr in ("propose", "close"):
        if not callable(getattr(proposer, attr, None)):
            raise ProposerConformanceError(pid, "protocol", f"the proposer has no method {attr}()")
    frames = tuple(images) if images is not None else _frames()
    if instruction is None:
        instruction = loaded.task.instruction
    cases: list[str] = []
    errors: list[str] = []
    functions: dict[str, str | None] = {}
    for oid, (case, state) in enumerate(odd_states(loaded, n=n, seed=seed)):
        for value in state.values():
            if isinstance(value, float) and not math.isfinite(value):  # pragma: no cover
                raise AssertionError("odd_states produced a non-finite value")
        state = {**state, "timestamp": float(oid)}  # as the loop builds it
        obs = ProposerInput.for_state(
            state, loaded, observation_id=oid, images=frames, instruction=instruction
        )
        try:
            reply = proposer.propose(obs)
        except Exception as exc:
            raise ProposerConformanceError(
                pid,
                "no-raise",
                f"propose raised {type(exc).__name__}: {exc}; model failures "
                "must be replies with error=... (the gate then rejects)",
                case,
            ) from exc
        checked = _check_reply(pid, case, obs, reply)
        cases.append(case)
        functions[case] = checked.function
        if checked.error is not None:
            errors.append(case)
    if close:
        for attempt in ("first", "second"):
            try:
                proposer.close()
            except Exception as exc:
                raise ProposerConformanceError(
                    pid, "close", f"the {attempt} close() raised {type(exc).__name__}: {exc}"
                ) from exc
    return ConformanceReport(pid, tuple(cases), len(cases), tuple(errors), functions)
