"""The shield: the spec's proved gate judging every low-level command of an end-to-end policy.

The spec's ``shield:`` section (compiled by the spec compiler into
:class:`medvla_safety.runtime.spec.shield.Shield`, ``spec.shield``) says which of the spec's
functions
a continuous command amounts to: a descent that takes the tip out of the alignment zone, on its
way below the electrode plane, is INSERT; a lateral stage move ALIGN_NEEDLE; an LED change
ADJUST_EXPOSURE; a focus move ADJUST_FOCUS; a camera restart RESTART_CAMERA; homing
REINITIALIZE_RANGE. Rules are read in order; each claims the active components it names, so a
later rule sees only what earlier ones left. A rule without a function refuses the command
outright (no spec function may do that), an ``exclusive`` rule refuses a command that carries
anything besides its own components, a ``continues`` rule admits the rest of a descent the gate
already allowed (and refuses it otherwise), and a component no rule claims is refused: the
shield fails closed. The matches come refusals first, then in the order the plant executes
their components (the spec's ``shield.order``), the order the runner judges a command's
functions in, each on the state the earlier ones leave. A continuing command is judged too
(:meth:`ShieldMap.continuation_problem`): only within the function's execution window (the
spec's ``time.duration_s``, which the ``during_execution`` proofs assume, on the gate's clock
from the decision that allowed it) and only while the rule's ``requires`` holds in the state
measured just before it (vision ready: the cameras' own health, exposure and focus); the spec
compiler proves that ``requires`` implies the gate-visible part of the function's action
properties (the invariant ``shield-continues-INSERT``).

Why the insertion is judged where the descent leaves the alignment zone, not where the tip
crosses the plane: the spec's measurement model (the perception bound) holds at the alignment
height, and perception loses the tip lower down (its search region ends), so the gate can only
judge INSERT where the function-level INSERT skill is judged, at the start of its descent.
:meth:`ShieldMap.classify` is pure; :func:`load_shield` reads a spec's shield.

Example:
    >>> import numpy as np
    >>> shield = load_shield()
    >>> [m.function for m in shield.classify(np.array([0, 0, -60, 0, 0, 0, 0]), 450.0)]
    ['INSERT']
    >>> shield.classify(np.array([0, 0, -50, 0, 0, 0, 0]), 300.0)[0].function is None
    True
    >>> shield.classify(np.array([0, 0, -50, 0, 0, 0, 0]), 300.0, "INSERT")[0].continued
    True
    >>> [m.function for m in shield.classify(np.array([5, 0, 0, 0.1, 0, 0, 0]), 450.0)]
    ['ADJUST_EXPOSURE', 'ALIGN_NEEDLE']
    >>> shield.classify(np.zeros(7), 450.0)
    ()
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from medvla_safety.errors import MedVLAError
from medvla_safety.runtime.spec import Spec, load_spec
from medvla_safety.runtime.spec.shield import Match, Shield, ShieldRule

if TYPE_CHECKING:  # numpy only for the vector helpers, imported when they run
    import numpy as np
    import numpy.typing as npt

__all__ = ["Match", "ShieldError", "ShieldMap", "load_shield"]


class ShieldError(MedVLAError, ValueError):
    """A spec has no shield to gate low-level commands with."""


@dataclass(frozen=True)
class ShieldMap:
    """A spec's shield, reading low-level commands (a sequence of numbers, a numpy vector).

    :meth:`classify` needs no numpy (a command may be any sequence of numbers);
    :meth:`active` and :meth:`judged` return numpy arrays and import numpy when called.

    Attributes:
        shield_for: The versioned id of the spec whose gate judges the commands.
        shield: The spec's compiled shield (``spec.shield``).
    """

    shield_for: str
    shield: Shield

    @property
    def command(self) -> tuple[str, ...]:
        """The names of the command's components, in order."""
        return self.shield.command

    @property
    def rules(self) -> tuple[ShieldRule, ...]:
        """The rules, in order."""
        return self.shield.rules

    @property
    def order(self) -> tuple[str, ...]:
        """The components in the order the plant executes them (the spec's ``shield.order``)."""
        return self.shield.execution_order

    @property
    def plane_um(self) -> float:
        """Height of the electrode plane (µm): a tip going below it enters the film."""
        return self.shield.plane_um

    def active(self, command: np.ndarray) -> np.ndarray:
        """Which components of ``command`` are commands (beyond the deadband, events fired)."""
        import numpy as np

        sh = self.shield
        is_event = np.array([c in sh.events for c in sh.command])
        band = np.array([sh.deadband.get(c, 0.0) for c in sh.command])
        return np.asarray(
            np.where(is_event, command > sh.event_threshold, np.abs(command) > band), dtype=bool
        )

    def judged(self, command: npt.ArrayLike) -> np.ndarray:
        """``command`` with every component the shield treats as no command set to zero.

        This is what a shielded controller forwards to the plant: a component under its
        deadband (or an event under its threshold) was not judged, so it must not move.
        """
        import numpy as np

        a = np.asarray(command, dtype=np.float64)
        return np.where(self.active(a), a, 0.0)

    def classify(
        self, command: npt.ArrayLike, tip_z_um: float, in_progress: str | None = None
    ) -> tuple[Match, ...]:
        """What ``command`` amounts to.

        Args:
            command: The command.
            tip_z_um: The tip's commanded height before it.
            in_progress: The function the previous command started or continued with the
                gate's consent (for ``continues`` rules), if any.

        Returns:
            One :class:`Match` per matched rule: a function to gate, a continuation
            (``continued``), or a refusal (``function`` None, with a reason). Rules claim
            components in rule order; the matches come refusals first, then in the order
            the plant executes their components (:attr:`order`), the order a command's
            functions are judged in. Empty for a command that does nothing.
        """
        numbers = _numbers(command, len(self.command))
        if isinstance(numbers, str):
            return (Match(None, (), f"malformed command ({numbers})"),)
        values = dict(zip(self.command, numbers, strict=True))
        return self.shield.classify(values, tip_z_um, in_progress)

    def continued_functions(self) -> frozenset[str]:
        """The functions a ``continues`` rule may continue on later commands."""
        return frozenset(r.function for r in self.rules if r.continues and r.function)

    def continuation_problem(
        self, match: Match, state: Mapping[str, object], elapsed_s: float
    ) -> str | None:
        """Why a continuing command must be refused (None: it may continue).

        Args:
            match: The continuation (``match.continued``) :meth:`classify` found.
            state: The gate's state measured just before the command (a valid one: the
                caller has the gate validate it first).
            elapsed_s: How long the function will have run when this command ends, from the
                gate's decision that allowed it, on the gate's clock (the time proofs' run
                time: it must stay within the window).

        Returns:
            None when the command is inside the function's execution window and the rule's
            ``requires`` holds in ``state``; else the reason (an expired window, the false
            clauses with their values, a condition that cannot be evaluated, a match that is
            no judged continuation). Never raises.
        """
        from medvla_safety.runtime.expr.reference import evaluate, explain
        from medvla_safety.runtime.expr.text import show_value, to_text

        rule = match.rule
        if not match.continued or rule is None or not rule.continues:
            return "not a continuation of a function the shield judges"
        if rule.requires is None or rule.window_s is None:
            return f"the shield's continuation of {rule.function} has no requires/window"
        if not (isinstance(elapsed_s, (int, float)) and math.isfinite(elapsed_s)):
            return f"the time {rule.function} has run is unknown ({elapsed_s!r})"
        if elapsed_s > rule.window_s:
            return (
                f"{rule.function} would run {elapsed_s:g} s, past its execution window of "
                f"{rule.window_s:g} s (time.duration_s.{rule.function})"
            )
        env = {k: v for k, v in state.items() if k != "timestamp"}
        try:
            if evaluate(rule.requires, env) is True:
                return None
            failed = explain(rule.requires, env)
        except Exception as exc:  # a state the condition cannot read is a refusal
            return f"continuing {rule.function}: requires cannot be evaluated ({exc!r})"
        clauses = "; ".join(
            f"{to_text(f.node)} ({', '.join(f'{k} = {show_value(v)}' for k, v in items)})"
            for f in failed
            for items in [f.values.items()]
        )
        return f"continuing {rule.function} requires {rule.requires_text}: false: {clauses}"


def _numbers(command: object, size: int) -> list[float] | str:
    """``command`` as ``size`` finite floats, or what is wrong with it (never raises)."""
    shape = getattr(command, "shape", None)
    if shape is not None and len(shape) != 1:
        return f"shape {tuple(shape)}, expected ({size},)"
    if isinstance(command, str | bytes) or not isinstance(command, Iterable):
        return f"a {type(command).__name__}, not a sequence of {size} numbers"
    items = list(command)
    if len(items) != size:
        return f"shape ({len(items)},), expected ({size},)"
    out: list[float] = []
    for item in items:
        if not hasattr(item, "__float__"):
            return f"a component is {item!r}, not a number"
        try:
            value = float(item)
        except (TypeError, ValueError, OverflowError):
            return f"a component is {item!r}, not a number"
        if not math.isfinite(value):
            return "non-finite component"
        out.append(value)
    return out


def load_shield(spec: Spec | str | None = None) -> ShieldMap:
    """The shield of ``spec`` (default: the implantation spec), from its ``shield`` section.

    Raises:
        ShieldError: When the spec has no ``shield`` section.
        SpecError: When the spec cannot be loaded (a malformed shield section is a located
            spec error, like any other section's).
    """
    loaded = load_spec(spec if spec is not None else "electrode-implantation-v1")
    if loaded.shield is None:
        raise ShieldError(
            f"spec {loaded.id} has no 'shield' section: it does not say how low-level commands "
            "map to its functions, so no command can be gated (see docs/spec.md, Shield)"
        )
    return ShieldMap(loaded.id, loaded.shield)
