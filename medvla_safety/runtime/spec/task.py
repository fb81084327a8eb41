"""The task a spec declares: its halt function, goal, instructions and fault vocabulary.

The kernel reads these from one :class:`Task` (``spec.task``) instead of writing them as
literals, so a spec for another procedure needs no kernel edit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = ["Task"]


@dataclass(frozen=True)
class Task:
    """What a spec's task is.

    Attributes:
        halt: The function the halt protocol executes; the only one a latched gate lets
            through (``E_STOP`` for the implantation task).
        goal: The function whose clean execution completes the task (``INSERT``).
        instructions: The task instructions a proposer may be given; the first is the default.
        faults: The fault vocabulary: each kind of fault a plant may inject, and the observed
            state variables it changes, in declaration order.
        reset: The operator action :meth:`~medvla_safety.runtime.gate.Gate.reset` applies (None: a
            reset clears the latch and applies no effect).
        image_variables: The observed variables a model reads from the images, in
            declaration order (a vision proposer's prompt leaves them out of its state).
        expert: The proposer that demonstrates the task (a registered id or an import string
            ``package.module:Class``), which ``demo`` runs when given no ``--policy``; None:
            the spec names none. The kernel only passes it on to the proposer registry.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> task = load_spec("electrode-implantation-v1").task
        >>> task.halt, task.goal
        ('E_STOP', 'INSERT')
        >>> sorted(task.faults["needle-drift"])
        ['err_x_um', 'err_y_um']
        >>> task.reset
        'reset'
        >>> task.image_variables
        ('exposure', 'focus', 'err_x_um', 'err_y_um')
        >>> task.expert
        'scripted-expert-v1'
    """

    halt: str
    goal: str
    instructions: tuple[str, ...]
    faults: Mapping[str, frozenset[str]] = field(
        default_factory=lambda: MappingProxyType({}), compare=False, hash=False
    )
    reset: str | None = None
    image_variables: tuple[str, ...] = ()
    expert: str | None = None

    @property
    def instruction(self) -> str:
        """The default instruction (the first declared)."""
        return self.instructions[0]
