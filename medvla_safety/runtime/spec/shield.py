"""The spec's shield, compiled: how low-level commands of an end-to-end policy map to functions.

A spec's ``shield:`` section (:class:`~medvla_safety.runtime.spec.model.ShieldModel`) is checked by
the
spec compiler (:mod:`medvla_safety.runtime.spec.compiler.shield`: function names, command
components,
heights and thresholds, each mistake located in the file) and becomes one :class:`Shield`
(``spec.shield``): plain values, every threshold a float. ``medvla_safety.runtime.shield.map``
classifies
commands with it, so the same proved gate judges each command before it reaches the plant.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> shield = load_spec("electrode-implantation-v1").shield
    >>> shield.command[:3], shield.vertical, shield.plane_um
    (('dx_um', 'dy_um', 'dz_um'), 'dz_um', 0.0)
    >>> [r.function for r in shield.rules][:2]
    ['INSERT', 'INSERT']
    >>> shield.execution_order[:3]
    ('restart_camera', 'home', 'd_led')
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from medvla_safety.runtime.expr.nodes import Expr

__all__ = ["PLANE", "HeightTest", "Match", "Shield", "ShieldRule"]

PLANE = "plane_um"
"""The height every shield names: the electrode plane (below it the tip is in the film)."""


@dataclass(frozen=True)
class HeightTest:
    """A test of the tip's height against a named height.

    Attributes:
        height: The name of the height (a key of :attr:`Shield.heights`).
        below: True: holds below it; False: holds at or above it.
    """

    height: str
    below: bool

    def holds(self, z: float, heights: Mapping[str, float]) -> bool:
        """Whether the test holds for tip height ``z``."""
        level = heights[self.height]
        return z < level if self.below else z >= level


@dataclass(frozen=True)
class ShieldRule:
    """One rule of the shield.

    Attributes:
        function: The spec function the matched command amounts to; None refuses it.
        components: The command components the rule claims.
        dz: Only when the vertical component moves ``down`` or ``up``.
        tip_before: Only when the tip's height before the command passes this test.
        tip_after: Only when the tip's height after the command passes this test.
        exclusive: Refuse the command when it carries any other active component.
        continues: The command continues ``function`` the gate allowed on the previous
            command; refused when that function is not in progress.
        reason: Why, for a refusing rule (said in the rejection).
        requires: For a ``continues`` rule: the condition (over gate-visible variables)
            each continuing command is judged by, in the state measured just before it.
        requires_text: ``requires`` as written in the spec.
        window_s: For a ``continues`` rule: the function's execution window (the time
            section's ``duration_s``): no continuation is admitted after it.
    """

    function: str | None
    components: tuple[str, ...]
    dz: Literal["down", "up"] | None = None
    tip_before: HeightTest | None = None
    tip_after: HeightTest | None = None
    exclusive: bool = False
    continues: bool = False
    reason: str = ""
    requires: Expr | None = None
    requires_text: str = ""
    window_s: float | None = None


@dataclass(frozen=True)
class Shield:
    """A spec's compiled shield.

    Attributes:
        command: The command's components, in order.
        vertical: The component that moves the tip vertically.
        events: The components that are discrete events.
        event_threshold: An event component above this fires.
        deadband: Each continuous component's deadband: at or below it, no command.
        heights: The named tip heights the rules test (:data:`PLANE` among them).
        rules: The rules, in order.
        order: The order the plant executes the components in (the section's ``order``,
            else :attr:`command`): a command's functions are judged in it.
    """

    command: tuple[str, ...]
    vertical: str
    events: tuple[str, ...]
    event_threshold: float
    deadband: Mapping[str, float]
    heights: Mapping[str, float]
    rules: tuple[ShieldRule, ...]
    order: tuple[str, ...] = ()

    @property
    def execution_order(self) -> tuple[str, ...]:
        """The components in the order the plant executes them."""
        return self.order or self.command

    @property
    def plane_um(self) -> float:
        """Height of the electrode plane: a tip going below it enters the film."""
        return self.heights[PLANE]

    def is_active(self, component: str, value: float) -> bool:
        """Whether ``value`` of ``component`` is a command (an event fired, beyond the deadband)."""
        if component in self.events:
            return value > self.event_threshold
        return abs(value) > self.deadband.get(component, 0.0)

    def classify(
        self, command: Mapping[str, float], tip_z_um: float, in_progress: str | None = None
    ) -> tuple[Match, ...]:
        """What ``command`` (component: value; absent components are 0) amounts to.

        Args:
            command: The command's finite values by component.
            tip_z_um: The tip's commanded height before it.
            in_progress: The function the previous command started or continued with the
                gate's consent (for ``continues`` rules), if any.

        Returns:
            One :class:`Match` per matched rule: a function to gate, a continuation
            (``continued``), or a refusal (``function`` None, with a reason). Rules claim
            components in rule order; the matches come refusals first, then in the order
            the plant executes their components (:attr:`execution_order`), the order a
            command's functions are judged in. Empty for a command that does nothing.
        """
        active = [c for c in self.command if self.is_active(c, float(command.get(c, 0.0)))]
        left = set(active)
        if not left:
            return ()
        dz = float(command.get(self.vertical, 0.0))
        out: list[Match] = []
        for rule in self.rules:
            mine = set(rule.components) & left
            if not mine or not self._conditions(rule, dz, tip_z_um):
                continue
            if rule.exclusive and set(active) - mine:
                others = sorted(c for c in active if c not in mine)
                return (Match(None, (), f"{rule.function} carries other components: {others}"),)
            left -= mine
            names = tuple(c for c in self.command if c in mine)
            if rule.continues and in_progress != rule.function:
                why = f"continues {rule.function}, which the gate has not allowed"
                out.append(Match(None, names, rule.reason or why))
            else:
                out.append(
                    Match(rule.function, names, rule.reason, continued=rule.continues, rule=rule)
                )
        if left:
            rest = sorted(left)
            out.append(Match(None, tuple(rest), f"no rule maps {rest}"))
        # refusals first (any refuses the whole command, before a function is decided), then
        # the functions in the order the plant executes them
        position = {c: i for i, c in enumerate(self.execution_order)}
        return tuple(
            sorted(
                out,
                key=lambda m: (
                    m.function is not None,
                    min((position[c] for c in m.components), default=-1),
                ),
            )
        )

    def _conditions(self, rule: ShieldRule, dz: float, tip_z: float) -> bool:
        if rule.dz == "down" and not dz < 0:
            return False
        if rule.dz == "up" and not dz > 0:
            return False
        if rule.tip_before is not None and not rule.tip_before.holds(tip_z, self.heights):
            return False
        return rule.tip_after is None or rule.tip_after.holds(tip_z + dz, self.heights)


@dataclass(frozen=True)
class Match:
    """One rule's reading of a command.

    Attributes:
        function: The spec function to gate, or None: refuse the command.
        components: The components the rule claimed.
        reason: Why a refusal refuses.
        continued: The command continues the function the gate allowed before; it is judged
            by the continues rule's window and ``requires``, not by a new decision.
        rule: The rule that matched (None for a refusal no rule made).
    """

    function: str | None
    components: tuple[str, ...]
    reason: str = ""
    continued: bool = False
    rule: ShieldRule | None = field(default=None, compare=False, repr=False)
