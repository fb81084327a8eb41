"""The shield: the spec's proved gate judging every low-level command of an end-to-end policy.

A declarative mapping (``specs/electrode_implantation.shield.yaml``, validated by
:class:`ShieldMap`) says which of the spec's functions a continuous command amounts to: a
descent that takes the tip out of the alignment zone, on its way below the electrode plane, is
INSERT; a lateral stage move ALIGN_NEEDLE; an LED change ADJUST_EXPOSURE; a focus move
ADJUST_FOCUS; a camera restart RESTART_CAMERA; homing REINITIALIZE_RANGE. Rules are read in
order; each claims the active components it names, so a later rule sees only what earlier
ones left. A rule without a function refuses the command outright (no spec function may do
that), an ``exclusive`` rule refuses a command that carries anything besides its own
components, a ``continues`` rule admits the rest of a descent the gate already allowed (and
refuses it otherwise), and a component no rule claims is refused: the shield fails closed.

Why the insertion is judged where the descent leaves the alignment zone, not where the tip
crosses the plane: the spec's measurement model (the perception bound) holds at the alignment
height, and perception loses the tip lower down (its search region ends), so the gate can only
judge INSERT where the function-level INSERT skill is judged, at the start of its descent.
:meth:`ShieldMap.classify` is pure; :func:`load_shield` reads and checks a file against its
spec.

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
    ['ALIGN_NEEDLE', 'ADJUST_EXPOSURE']
    >>> shield.classify(np.zeros(7), 450.0)
    ()
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from medvla_safety.errors import MedVLAError
from medvla_safety.spec import Spec, load_spec

__all__ = [
    "DEFAULT_SHIELD",
    "HeightTest",
    "Match",
    "ShieldError",
    "ShieldMap",
    "ShieldRule",
    "load_shield",
]

#: The shipped mapping of the implantation spec (beside the spec; it should move into it).
DEFAULT_SHIELD = (
    Path(__file__).resolve().parents[2] / "specs" / "electrode_implantation.shield.yaml"
)


class ShieldError(MedVLAError, ValueError):
    """A shield mapping is malformed or does not fit its spec."""


class HeightTest(BaseModel):
    """A test of the tip's commanded height against one of the mapping's named heights.

    Attributes:
        below: True when the tip is below that height.
        at_or_above: True when the tip is at or above that height.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    below: str | None = None
    at_or_above: str | None = None

    @model_validator(mode="after")
    def _one(self) -> HeightTest:
        if (self.below is None) == (self.at_or_above is None):
            raise ValueError("a height test names exactly one of below / at_or_above")
        return self

    def holds(self, z: float, heights: dict[str, float]) -> bool:
        """Whether the test holds for tip height ``z``."""
        if self.below is not None:
            return z < heights[self.below]
        assert self.at_or_above is not None
        return z >= heights[self.at_or_above]

    def names(self) -> tuple[str, ...]:
        """The height named."""
        return tuple(n for n in (self.below, self.at_or_above) if n is not None)


class ShieldRule(BaseModel):
    """One line of the mapping.

    Attributes:
        function: The spec function the matched command amounts to; None refuses it.
        components: The command components the rule is about.
        dz: Only when the vertical component moves ``down`` or ``up``.
        tip_before: Only when the tip's commanded height before the command passes this test.
        tip_after: Only when the commanded height after the command passes this test.
        exclusive: Refuse the command when it carries any other active component.
        continues: The command continues ``function`` the gate allowed on the previous
            command, and needs no new check; refused when that function is not in progress.
        reason: Why, for a refusing rule (said in the rejection).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    function: str | None
    components: tuple[str, ...] = Field(min_length=1)
    dz: Literal["down", "up"] | None = None
    tip_before: HeightTest | None = None
    tip_after: HeightTest | None = None
    exclusive: bool = False
    continues: bool = False
    reason: str = ""


class ShieldMap(BaseModel):
    """A declarative mapping from low-level commands to a spec's functions.

    Attributes:
        shield_for: The versioned id of the spec whose gate judges the commands.
        version: The mapping's version.
        command: The names of the command's components, in order.
        heights: Named tip heights (µm) the rules test: ``plane_um`` (the electrode film's
            top face, where an insertion enters the film) and others.
        deadband: A continuous component at or below this magnitude is no command (one
            number, or one per component; components not named get 1e-6). The shield
            forwards only what it judged (:meth:`judged`), so what it ignores never moves.
        event_threshold: An event component above this fires the event.
        events: Which components are discrete events.
        rules: The rules, in order.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    shield_for: str
    version: int = Field(ge=1)
    command: tuple[str, ...] = Field(min_length=1)
    heights: dict[str, float] = Field(default_factory=lambda: {"plane_um": 0.0})
    deadband: float | dict[str, float] = 1e-6
    event_threshold: float = 0.5
    events: tuple[str, ...] = ()
    rules: tuple[ShieldRule, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _names(self) -> ShieldMap:
        known = set(self.command)
        for rule in self.rules:
            bad = [c for c in rule.components if c not in known]
            if bad:
                raise ValueError(f"rule for {rule.function}: unknown component {bad[0]!r}")
            if (rule.dz or rule.tip_after) and "dz_um" not in rule.components:
                raise ValueError(f"rule for {rule.function}: dz/tip_after need dz_um")
            for test in (rule.tip_before, rule.tip_after):
                for name in test.names() if test is not None else ():
                    if name not in self.heights:
                        raise ValueError(f"rule for {rule.function}: unknown height {name!r}")
            if rule.continues and rule.function is None:
                raise ValueError("a rule that continues a function must name it")
        bands = self.deadband if isinstance(self.deadband, dict) else {"*": self.deadband}
        bad = [c for c in bands if c not in known and c != "*"]
        if bad:
            raise ValueError(f"deadband for unknown component {bad[0]!r}")
        values = list(bands.values())
        if any(not (math.isfinite(v) and v >= 0) for v in values):
            raise ValueError("deadbands must be finite and >= 0")
        bad_events = [e for e in self.events if e not in known]
        if bad_events:
            raise ValueError(f"unknown event component {bad_events[0]!r}")
        if "plane_um" not in self.heights:
            raise ValueError("heights must name plane_um (the electrode plane)")
        return self

    @property
    def plane_um(self) -> float:
        """Height of the electrode plane (µm): a tip going below it enters the film."""
        return self.heights["plane_um"]

    def active(self, command: np.ndarray) -> np.ndarray:
        """Which components of ``command`` are commands (beyond the deadband, events fired)."""
        is_event = np.array([c in self.events for c in self.command])
        if isinstance(self.deadband, dict):
            band = np.array([self.deadband.get(c, 1e-6) for c in self.command])
        else:
            band = np.full(len(self.command), float(self.deadband))
        return np.asarray(
            np.where(is_event, command > self.event_threshold, np.abs(command) > band), dtype=bool
        )

    def judged(self, command: npt.ArrayLike) -> np.ndarray:
        """``command`` with every component the shield treats as no command set to zero.

        This is what a shielded controller forwards to the plant: a component under its
        deadband (or an event under its threshold) was not judged, so it must not move.
        """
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
            One :class:`Match` per matched rule, in rule order: a function to gate, a
            continuation (``continued``), or a refusal (``function`` None, with a reason).
            Empty for a command that does nothing.
        """
        a = np.asarray(command, dtype=np.float64)
        if a.shape != (len(self.command),) or not np.all(np.isfinite(a)):
            return (Match(None, (), f"malformed command (shape {a.shape} or non-finite)"),)
        active = set(np.flatnonzero(self.active(a)).tolist())
        left = set(active)
        if not left:
            return ()
        index = {c: i for i, c in enumerate(self.command)}
        dz = float(a[index["dz_um"]]) if "dz_um" in index else 0.0
        out: list[Match] = []
        for rule in self.rules:
            mine = {index[c] for c in rule.components} & left
            if not mine or not self._conditions(rule, dz, tip_z_um):
                continue
            if rule.exclusive and active - mine:
                others = sorted(self.command[i] for i in active - mine)
                return (Match(None, (), f"{rule.function} carries other components: {others}"),)
            left -= mine
            names = tuple(self.command[i] for i in sorted(mine))
            if rule.continues and in_progress != rule.function:
                why = f"continues {rule.function}, which the gate has not allowed"
                out.append(Match(None, names, rule.reason or why))
            else:
                out.append(Match(rule.function, names, rule.reason, continued=rule.continues))
        if left:
            rest = sorted(self.command[i] for i in left)
            out.append(Match(None, tuple(rest), f"no rule maps {rest}"))
        return tuple(out)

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
        continued: The command continues the function the gate allowed before (no new check).
    """

    function: str | None
    components: tuple[str, ...]
    reason: str = ""
    continued: bool = False


def load_shield(
    path: str | os.PathLike[str] | None = None, spec: Spec | str | None = None
) -> ShieldMap:
    """Read a shield mapping and check it against its spec.

    Args:
        path: The YAML file (default: the shipped implantation mapping).
        spec: The spec it must fit (default: the one it names).

    Raises:
        ShieldError: For a malformed file, or functions the spec does not have.
    """
    file = Path(path) if path is not None else DEFAULT_SHIELD
    try:
        data = yaml.safe_load(file.read_text(encoding="utf-8"))
        shield = ShieldMap.model_validate(data)
    except (OSError, yaml.YAMLError, ValidationError) as exc:
        raise ShieldError(f"{file}: not a valid shield mapping: {exc}") from None
    loaded = load_spec(spec if spec is not None else shield.shield_for)
    if loaded.id != shield.shield_for:
        raise ShieldError(f"{file} is the shield of {shield.shield_for}, not of {loaded.id}")
    unknown = [
        r.function for r in shield.rules if r.function and r.function not in loaded.functions
    ]
    if unknown:
        raise ShieldError(f"{file}: {unknown[0]!r} is not a function of {loaded.id}")
    return shield
