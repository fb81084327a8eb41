"""Spec strength: mutate a spec, prove every mutant, and score how many the properties catch.

A mutant is the spec with one small change of the kind a careless edit makes: a guard clause
or conjunct dropped, a comparison flipped or loosened, a constant shifted, an environment rule
or an effect dropped, a function allowed to clear a latch, a figure of the time base scaled
up, a shield threshold scaled or a shield rule dropped. A mutant is *killed* when some
property is REFUTED for it; a *surviving* mutant is a change the properties would not catch,
which a reviewer should look at (it may be harmless, or a property may be missing).

A mutant is *equivalent* when Z3 proves it the same transition system as the original on the
reachable states (:mod:`medvla_safety.analysis.prove.equivalence`), or the same on every state the
gate
judges (floats); no property can kill it, so it is excluded from the score, with its proof.
Mutants of the time base and the shield, which the transition system does not contain, are
never cleared that way: they are proved in full (see :func:`_judge_beyond`).

Each mutant is also sorted by what it changes: the *design* (guards, effects on gate-visible
variables, the constants they read, the time base, the shield), the *requirement* (constants
only properties read) or the *assumptions* about the world (environment rules, assumptions,
domains of observed and hidden variables, effects on hidden variables). The score is over
non-equivalent design mutants; the other two are reported apart.

The package is laid out like :mod:`medvla_safety.analysis.fuzz`: :mod:`.records` (the mutant, its
result, the report and the stored artefact), :mod:`.operators` (every one-edit mutant),
:mod:`.classify` (what a mutant changes), :mod:`.judge` (one mutant proved in a worker) and
:mod:`.run` (the parallel run and its score).
"""

from __future__ import annotations

from medvla_safety.analysis.mutate.classify import category_of, guard_direction
from medvla_safety.analysis.mutate.operators import expression_mutations, mutants
from medvla_safety.analysis.mutate.records import (
    CATEGORIES,
    JUDGED,
    STATUSES,
    Category,
    Mutant,
    MutantEntry,
    MutantResult,
    MutationArtefact,
    MutationReport,
    Status,
    score_of,
)
from medvla_safety.analysis.mutate.run import run_mutation

__all__ = [
    "CATEGORIES",
    "JUDGED",
    "STATUSES",
    "Category",
    "Mutant",
    "MutantEntry",
    "MutantResult",
    "MutationArtefact",
    "MutationReport",
    "Status",
    "category_of",
    "expression_mutations",
    "guard_direction",
    "mutants",
    "run_mutation",
    "score_of",
]
