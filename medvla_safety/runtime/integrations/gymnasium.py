"""A Gymnasium wrapper whose every ``step`` is decided by the verified gate.

:class:`GatedEnv` maps each action to one of the spec's functions, builds the gate's state
from the latest observation (measured when the inner environment returned it), and asks
:meth:`Gate.check <medvla_safety.runtime.gate.Gate.check>`. An allowed action goes to the inner
environment; after it returns, the wrapper reports the function's completion
(:meth:`Gate.completed <medvla_safety.runtime.gate.Gate.completed>`) at the moment the new
observation
was taken, so the next state is judged as measured after the action finished. A rejected action
never reaches the inner environment: the gate has already run the halt protocol, and the step
returns the last observation (a copy), reward 0, ``terminated=True`` and the decision in
``info["gate"]``. A new episode (:meth:`GatedEnv.reset`) restarts the gate's run
(:meth:`Gate.restart <medvla_safety.runtime.gate.Gate.restart>`, recorded in the audit log).

Needs ``gymnasium`` (``pip install 'medvla-safety[gymnasium]'``).

Example:
    >>> import gymnasium as gym
    >>> from medvla_safety import Gate
    >>> from medvla_safety.runtime.integrations.gymnasium import GatedEnv
    >>> gate = Gate.from_spec("electrode-implantation-v1", allow_unverified=True)
    >>> env = GatedEnv(
    ...     gym.make("MountainCar-v0"),
    ...     gate,
    ...     state_fn=lambda obs, info: gate.spec.example_state(),
    ...     action_to_function=lambda action: "E_STOP",
    ... )
    >>> _ = env.reset(seed=0)
    >>> _, _, terminated, _, info = env.step(0)
    >>> info["gate"]["allowed"], info["gate"]["function"]
    (True, 'E_STOP')
"""

from __future__ import annotations

import copy
import logging
import re
from collections.abc import Callable, Mapping
from typing import Any, Generic, SupportsFloat, TypeVar

from medvla_safety.errors import AuditError, GateConfigError, MissingDependencyError
from medvla_safety.runtime.gate.decision import Check, Decision, Reason
from medvla_safety.runtime.gate.gate import Gate
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.gate.state import TIMESTAMP

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - exercised by the isolation test's blocker
    raise MissingDependencyError(
        "medvla_safety.runtime.integrations.gymnasium", "gymnasium", "gymnasium"
    ) from exc

__all__ = ["GatedEnv"]

log = logging.getLogger("medvla_safety.integrations.gymnasium")

ObsT = TypeVar("ObsT")
ActT = TypeVar("ActT")

StateFn = Callable[[Any, dict[str, Any]], Mapping[str, Any]]
"""``state_fn(obs, info)``: the spec's observed variables, measured in that observation."""

_UNSAFE = re.compile(r"[^ -;=?-~]")  # printable ASCII without '<' and '>': no tag can form
_MAX_ACTION_TEXT = 200


def _action_text(action: object) -> str:
    """A short, tag-free rendering of ``action`` for the audited proposal text."""
    try:
        text = repr(action)
    except Exception:
        text = f"<unprintable {type(action).__name__}>"
    return _UNSAFE.sub("?", text)[:_MAX_ACTION_TEXT]


class GatedEnv(gymnasium.Wrapper[ObsT, ActT, ObsT, ActT], Generic[ObsT, ActT]):
    """Gate every ``step`` of a Gymnasium environment through :meth:`Gate.check`.

    The gate's state is ``state_fn(obs, info)`` for the latest observation, with the gate's
    own controlled variables (:attr:`Gate.controlled`) and the observation's ``timestamp``
    (the gate's clock when the inner environment returned it) added where ``state_fn`` does not
    give them. The action's proposal is the triplet naming ``action_to_function(action)``, so
    the audit log records which action asked for which function.

    A mapping or ``state_fn`` that raises, or a mapping that returns anything but a string,
    is a rejection (recorded with :meth:`Gate.reject`, halt protocol run), never an exception
    out of ``step``. ``info["gate"]`` holds the decision's JSON form on every step (allowed
    or not); :attr:`last_decision` the full :class:`~medvla_safety.runtime.gate.Decision`, with its
    audit sequence number. The gate belongs to the caller: :meth:`close` closes the inner
    environment, not the gate. ``env.spec`` names the wrapper without its arguments (a live
    gate and its audit log cannot be copied), so ``env.spec.make()`` refuses to rebuild a
    gated environment (Gymnasium's "cannot be recreated") rather than make an ungated one.

    Args:
        env: The environment to gate.
        gate: The gate that decides (its spec, certificate, audit log and halt hooks).
        state_fn: ``state_fn(obs, info)``: the spec's observed variables in that observation
            (plain Python values: ``float(obs[0])``, not a NumPy scalar).
        action_to_function: The spec function an action asks for, e.g.
            ``lambda a: ("PUSH_LEFT", "PUSH_RIGHT")[int(a)]``.
        operator: Who restarts the gate's run on :meth:`reset` (recorded in the audit log).

    Raises:
        GateConfigError: ``gate`` is not a :class:`Gate`, or a callback is not callable.
    """

    def __init__(
        self,
        env: gymnasium.Env[ObsT, ActT],
        gate: Gate,
        state_fn: StateFn,
        action_to_function: Callable[[ActT], str],
        *,
        operator: str = "gymnasium-reset",
    ) -> None:
        if not isinstance(gate, Gate):
            raise GateConfigError(
                f"GatedEnv needs a medvla_safety Gate, not {type(gate).__name__} "
                "(build one with Gate.from_spec(spec, certificate))"
            )
        for name, fn in (("state_fn", state_fn), ("action_to_function", action_to_function)):
            if not callable(fn):
                raise GateConfigError(f"GatedEnv: {name} must be callable")
        super().__init__(env)
        self.gate = gate
        self.state_fn = state_fn
        self.action_to_function = action_to_function
        self.operator = operator
        self.last_decision: Decision | None = None
        self._obs: ObsT | None = None
        self._info: dict[str, Any] = {}
        self._measured_at = float("nan")
        self._halted = False

    # ---- the episode --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsT, dict[str, Any]]:
        """Start a new episode: the gate's run restarts (audited), then the inner env resets."""
        if not self.gate.at_start:
            self.gate.restart(operator=self.operator, reason="gymnasium reset: a new episode")
        obs, info = self.env.reset(seed=seed, options=options)
        self._remember(obs, info)
        self._halted = False
        self.last_decision = None
        return obs, info

    def step(self, action: ActT) -> tuple[ObsT, SupportsFloat, bool, bool, dict[str, Any]]:
        """Decide ``action`` with the gate; execute it only when allowed.

        Returns:
            The inner environment's step for an allowed action, with ``info["gate"]`` added;
            for a rejected one the last observation (a copy), reward 0.0,
            ``terminated=True``, ``truncated=False`` and ``info == {"gate": decision}``.

        Raises:
            GateConfigError: ``reset`` was never called, or the episode ended on a rejection
                (the gate is halted: call ``reset`` for a new episode).
        """
        if self._obs is None:
            raise GateConfigError("GatedEnv.step before reset(): call env.reset() first")
        if self._halted:
            raise GateConfigError(
                "GatedEnv.step after the gate rejected an action: the episode is over and the "
                "gate halted; call env.reset() for a new episode"
            )
        decision = self._decide(action)
        self.last_decision = decision
        verdict = decision.to_json()
        if not decision.allowed:
            self._halted = True
            return copy.deepcopy(self._obs), 0.0, True, False, {"gate": verdict}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._remember(obs, info)
        assert decision.function is not None
        try:  # the action finished when the inner step returned: the new obs is fresh
            self.gate.completed(decision.function, at=self._measured_at)
        except (AuditError, GateConfigError) as exc:
            log.warning("completion of %s not reported (%s)", decision.function, exc)
        return obs, reward, terminated, truncated, {**info, "gate": verdict}

    # ---- helpers ------------------------------------------------------------------------
    def _remember(self, obs: ObsT, info: dict[str, Any]) -> None:
        self._obs, self._info = obs, info
        self._measured_at = float(self.gate.clock())

    def _state(self) -> dict[str, Any]:
        assert self._obs is not None
        measured = self.state_fn(self._obs, self._info)
        if not isinstance(measured, Mapping):
            raise TypeError(f"state_fn returned {type(measured).__name__}, not a mapping")
        state: dict[str, Any] = {**self.gate.controlled, TIMESTAMP: self._measured_at}
        state.update(measured)
        return state

    def _decide(self, action: ActT) -> Decision:
        try:
            state = self._state()
        except Exception as exc:
            reason = Reason(Check.STATE, "state-fn-failed", f"state_fn raised {exc!r}"[:2000])
            return self.gate.reject({}, reason, _action_text(action))
        try:
            function = self.action_to_function(action)
            if type(function) is not str:
                raise TypeError(f"it returned {type(function).__name__}, not a function name")
        except Exception as exc:
            reason = Reason(
                Check.PROPOSER,
                "action-map-failed",
                f"action_to_function({_action_text(action)}) failed: {exc}"[:2000],
            )
            return self.gate.reject(state, reason, _action_text(action))
        raw = format_triplet(function, think=f"gymnasium action {_action_text(action)}")
        return self.gate.check(state, raw)
