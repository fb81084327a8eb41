"""The spec's shield, compiled: how low-level commands of an end-to-end policy map to functions.

A spec's ``shield:`` section (:class:`~medvla_safety.spec.model.ShieldModel`) is checked by the
spec compiler (:mod:`medvla_safety.spec.compiler.shield`: function names, command components,
heights and thresholds, each mistake located in the file) and becomes one :class:`Shield`
(``spec.shield``): plain values, every threshold a float. ``policy.e2e.shield`` classifies
commands with it, so the same proved gate judges each command before it reaches the plant.

Example:
    >>> from medvla_safety.spec import load_spec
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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from medvla_safety.expr.nodes import Expr

__all__ = ["PLANE", "HeightTest", "Shield", "ShieldRule"]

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
