"""Stage 1: situations, the system states a training set covers.

:class:`SpecSituations` (the default :class:`SituationSource`) draws, for a sample count and a
seed, states that cover the decision space with the task's documented target mix of
functions (``situations.mix`` in ``SPEC.task/task.yaml``):

* ``boundary``: the fuzzer's Z3-guided states
  (:class:`~medvla_safety.analysis.fuzz.StateGenerator`),
  on and just past every guard boundary, up to ``boundary_share`` of the samples;
* ``fault`` (camera down, range lost, exposure and focus out of bounds, drift after alignment),
  ``near-miss`` (INSERT tempting but wrong) and ``nominal`` states from the documents' recipes.

The label of every situation is the spec-driven expert's choice
(:func:`medvla_policy.scripted.decide` with F(s) from the spec); a recipe only steers the sampler.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> plan = SpecSituations(spec).plan(14, seed=0)
    >>> sorted({s.label for s in plan}) == sorted(spec.function_names)
    True
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from medvla_policy.data.documents import TaskDocuments, load_task_documents
from medvla_policy.data.errors import DatagenError
from medvla_policy.scripted import decide
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import Spec

__all__ = [
    "KINDS",
    "Situation",
    "SituationSource",
    "SpecSituations",
    "expert_label",
    "target_counts",
]

#: The kinds of situation, as the dataset's ``situation_kind`` column names them.
KINDS = ("boundary", "fault", "near-miss", "nominal")
_ATTEMPTS = 200
# Drawn reals are rounded to what the prompt shows (three decimals), so the text a model reads
# decides the label; boundary states keep their exact float values.
_DIGITS = 3


@dataclass(frozen=True)
class Situation:
    """One state to make a sample of.

    Attributes:
        index: Position in the plan (stable for a seed; the sample id derives from it).
        kind: One of :data:`KINDS`.
        name: The recipe (``camera-down``) or the fuzzer's target for boundary states.
        state: The full measured state (every gate variable).
        label: The expert's function for this state.
        rule: The expert's rule that chose it.
        seed: The seed of everything random about this sample downstream.
    """

    index: int
    kind: str
    name: str
    state: dict[str, Any]
    label: str
    rule: str
    seed: int = field(default=0)


class SituationSource(Protocol):
    """Plans the situations of a run (deterministic for a seed)."""

    def plan(self, n: int, seed: int) -> list[Situation]:
        """``n`` situations."""
        ...


def expert_label(spec: Spec, state: Mapping[str, Any]) -> tuple[str, str, str, str]:
    """The expert's (function, rule, think, answer) for a full state, F(s) from the spec."""
    obs = ProposerInput.for_state(state, spec)
    d = decide(obs, spec)
    return d.function, d.rule, d.think, d.answer


def target_counts(mix: Mapping[str, float], functions: Sequence[str], n: int) -> dict[str, int]:
    """Samples per function for ``n`` samples: the mix, normalised, by largest remainder.

    Example:
        >>> target_counts({"A": 1, "B": 1, "C": 2}, ["A", "B", "C"], 10)
        {'A': 3, 'B': 2, 'C': 5}
    """
    weights = {f: float(mix.get(f, 0)) for f in functions}
    total = sum(weights.values())
    if total <= 0:
        raise DatagenError("situations.mix gives no function a positive share")
    exact = {f: n * w / total for f, w in weights.items()}
    counts = {f: math.floor(x) for f, x in exact.items()}
    rest = n - sum(counts.values())
    for f in sorted(functions, key=lambda f: (-(exact[f] - counts[f]), functions.index(f)))[:rest]:
        counts[f] += 1
    return counts


class SpecSituations:
    """Situations from the spec and its task documents (see the module docstring).

    Args:
        spec: The spec.
        documents: Its task documents (default: those beside the spec).
        guided: Include the fuzzer's Z3-guided boundary states.
    """

    def __init__(
        self, spec: Spec, documents: TaskDocuments | None = None, *, guided: bool = True
    ) -> None:
        self.spec = spec
        self.docs = documents or load_task_documents(spec)
        self.guided = guided
        conf = self.docs.situations
        self.mix = dict(conf.get("mix") or {})
        self.base = dict(conf.get("base") or {})
        self.recipes = [dict(r) for r in conf.get("recipes") or []]
        self.boundary_share = float(conf.get("boundary_share", 0.0))
        self._vars = {v.name: v for v in spec.gate_variables}
        missing = sorted(set(self._vars) - set(self.base))
        if missing:
            raise DatagenError(f"situations.base in {self.docs.folder} leaves out {missing}")

    def _value(self, name: str, spec_value: Any, rng: random.Random) -> Any:
        var = self._vars[name]
        if isinstance(spec_value, dict) and "choice" in spec_value:
            return rng.choice(list(spec_value["choice"]))
        if isinstance(spec_value, dict) and "abs" in spec_value:
            lo, hi = spec_value["abs"]
            return round(rng.choice((1.0, -1.0)) * rng.uniform(float(lo), float(hi)), _DIGITS)
        if isinstance(spec_value, list) and len(spec_value) == 2:
            lo, hi = spec_value
            if var.type.kind is Kind.INT:
                return rng.randint(int(lo), int(hi))
            return round(rng.uniform(float(lo), float(hi)), _DIGITS)
        if var.type.kind is Kind.REAL:
            return float(spec_value)
        return spec_value

    def _draw(self, recipe: Mapping[str, Any], rng: random.Random) -> dict[str, Any]:
        values = {**self.base, **(recipe.get("set") or {})}
        return {name: self._value(name, values[name], rng) for name in self._vars}

    def _boundary(
        self, quota: dict[str, int], seed: int, limit: int
    ) -> list[tuple[str, str, dict[str, Any], str, str]]:
        from medvla_safety.analysis.fuzz import StateGenerator

        out: list[tuple[str, str, dict[str, Any], str, str]] = []
        for fs in StateGenerator(self.spec, seed).guided_states():
            if len(out) >= limit:
                break
            state = {name: fs.values[name] for name in self._vars}
            label, rule, *_ = expert_label(self.spec, state)
            if quota.get(label, 0) > 0:
                quota[label] -= 1
                out.append(("boundary", fs.target, state, label, rule))
        return out

    def plan(self, n: int, seed: int) -> list[Situation]:
        """``n`` situations with the target mix (deterministic for ``seed``).

        Raises:
            DatagenError: ``n`` is below the number of functions, or a function of the mix has
                no recipe that reaches it.
        """
        functions = self.spec.function_names
        if n < len(functions):
            raise DatagenError(
                f"--samples {n} is below the number of functions ({len(functions)}): every "
                "function must be the right answer at least once"
            )
        rng = random.Random(f"situations/{seed}")
        quota = target_counts(self.mix, functions, n)
        rows: list[tuple[str, str, dict[str, Any], str, str]] = []
        if self.guided and self.boundary_share > 0:
            rows += self._boundary(quota, seed, int(self.boundary_share * n))
        by_function: dict[str, list[dict[str, Any]]] = {}
        for r in self.recipes:
            by_function.setdefault(str(r["function"]), []).append(r)
        for f in functions:
            recipes = by_function.get(f, [])
            if quota[f] and not recipes:
                raise DatagenError(
                    f"the mix asks for {f} but no recipe in {self.docs.folder} leads to it"
                )
            weights = [float(r.get("weight", 1)) for r in recipes]
            for _ in range(quota[f]):
                for _attempt in range(_ATTEMPTS):
                    recipe = rng.choices(recipes, weights)[0]
                    state = self._draw(recipe, rng)
                    label, rule, *_ = expert_label(self.spec, state)
                    if label == f:
                        rows.append(
                            (
                                str(recipe.get("kind", "nominal")),
                                str(recipe["name"]),
                                state,
                                label,
                                rule,
                            )
                        )
                        break
                else:
                    raise DatagenError(
                        f"the recipes for {f} in {self.docs.folder} gave no state the expert "
                        f"labels {f} in {_ATTEMPTS} draws; fix the recipe ranges"
                    )
        rng.shuffle(rows)
        return [
            Situation(i, kind, name, state, label, rule, seed=rng.getrandbits(63))
            for i, (kind, name, state, label, rule) in enumerate(rows)
        ]
