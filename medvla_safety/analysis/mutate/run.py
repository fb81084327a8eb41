"""The mutation run: every mutant of a spec judged in parallel, scored."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from typing import Any, Literal

from medvla_safety.analysis.mutate.judge import WORKER_MODULES, judge_mutant
from medvla_safety.analysis.mutate.operators import mutants
from medvla_safety.analysis.mutate.records import Mutant, MutantResult, MutationReport


def run_mutation(
    spec_doc: dict[str, Any],
    *,
    executor: Any = None,
    options: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    only: Callable[[Mutant], bool] | None = None,
    killers: Literal["all", "first"] = "all",
) -> MutationReport:
    """Generate, prove and score the mutants of a spec document.

    Args:
        spec_doc: The spec document: a
            :func:`~medvla_safety.runtime.spec.document.spec_document` (exact numerals kept) or a
            YAML mapping.
        executor: Where to judge the mutants (default: local processes).
        options: ``SolverOptions`` fields for every proof (``seed`` is recorded).
        progress: Called as ``progress(done, total)``.
        only: Keep just the mutants this returns True for.
        killers: ``all`` (every property a shallow search refutes is listed in
            ``killed_by``, so each property's kills count: the traceability matrix and the
            assurance case read them) or ``first`` (stop at the first refutation: faster,
            but ``killed_by`` then names one property, and per-property kills are not
            counted).
    """
    import time

    from medvla_safety.analysis.executor import LocalExecutor
    from medvla_safety.runtime.spec import load_spec

    start = time.perf_counter()
    original = load_spec(spec_doc)
    executor = executor or LocalExecutor()
    if isinstance(executor, LocalExecutor):
        # the workers start (and import the prover) while this process proves the original
        executor.start(WORKER_MODULES)
    try:
        return _run_mutation(original, executor, options, progress, only, killers, start)
    finally:
        if isinstance(executor, LocalExecutor):
            executor.close()  # workers no map used (this raised first)


def _run_mutation(
    original: Any,
    executor: Any,
    options: dict[str, Any] | None,
    progress: Callable[[int, int], None] | None,
    only: Callable[[Mutant], bool] | None,
    killers: Literal["all", "first"],
    start: float,
) -> MutationReport:
    """:func:`run_mutation` once the spec has loaded and the executor is chosen."""
    import time

    from medvla_safety.analysis.prove import SolverOptions, prove
    from medvla_safety.analysis.prove.checks import lemma_of
    from medvla_safety.runtime.spec.document import spec_document

    doc = spec_document(original)
    todo = [m for m in mutants(doc) if only is None or only(m)]
    # deep enough to reach the end of a run's budget, so budget mutants are decided
    opts = {"bmc_depth": 16, **(options or {})}
    solver_options = SolverOptions(**opts)
    # the original's proved invariants: the equivalence proofs' reachable-state lemmas
    base = prove(original, solver_options)
    proved = [r.id for r in base.results if r.verdict.value == "PROVED"]
    lemma_ids = [p.id for p in original.properties if p.id in proved and lemma_of(original, p)]
    job = {
        "original": doc,
        # the cache key of the workers' copy: the document as written (the canonical sha256
        # ignores the order of variables and functions, which the encodings compared share)
        "original_key": hashlib.sha256(json.dumps(doc).encode()).hexdigest(),
        "lemmas": lemma_ids,
        "options": opts,
        "killers": killers,
    }
    jobs = [(m.doc, {**job, "operator": m.operator, "description": m.description}) for m in todo]
    raw = executor.map(judge_mutant, jobs, progress)
    results = tuple(
        MutantResult(
            m.id,
            m.operator,
            m.description,
            r["status"],
            tuple(r["killed_by"]),
            r["detail"],
            r["seconds"],
            r.get("category", "design"),
            r.get("change", ""),
            r.get("equivalence"),
            r.get("cpu_seconds", 0.0),
        )
        for m, r in zip(todo, raw, strict=True)
    )
    return MutationReport(
        spec=original.ref,
        results=results,
        seconds=time.perf_counter() - start,
        seed=solver_options.seed,
        killers=killers,
        original={
            "verdict": base.verdict.value,
            "not_proved": [r.id for r in base.results if r.verdict.value != "PROVED"],
            "lemmas": lemma_ids,
        },
    )
