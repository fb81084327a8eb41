"""The ``fuzz.json`` artefact as a pydantic model: the writer and every reader share it.

:class:`FuzzArtefact` is what :meth:`~medvla_safety.analysis.fuzz.run.FuzzReport.to_json` writes and
what the CLI and the safety report read; the verdict "the gate failed" is computed once, as
:attr:`FuzzArtefact.gate_failed`.

Example:
    >>> art = FuzzArtefact.model_validate(
    ...     {"spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64}, "policy": {},
    ...      "seed": 0, "states": {"invalid_states": {"checked": 3, "accepted": []}}})
    >>> art.gate_failed
    False
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from medvla_safety.artefact import Artefact
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = ["FuzzArtefact", "InvalidStates", "ScenarioFuzzing", "StateFuzzing"]


class InvalidStates(Artefact):
    """The invalid states the state campaign showed the gate, and any it accepted."""

    checked: int = 0
    accepted: list[dict[str, Any]] = Field(default_factory=list)


class StateFuzzing(Artefact):
    """The state campaign's figures (``states`` in ``fuzz.json``)."""

    decisions: int = 0
    seconds: float = 0.0
    throughput: int | None = None
    by_function: dict[str, dict[str, Any]] = Field(default_factory=dict)
    findings: list[dict[str, Any]] = Field(default_factory=list)
    invalid_states: InvalidStates = Field(default_factory=InvalidStates)
    coverage: dict[str, list[bool]] = Field(default_factory=dict)
    origins: dict[str, int] = Field(default_factory=dict)


class ScenarioFuzzing(Artefact):
    """The scenario campaign's figures (``scenarios`` in ``fuzz.json``)."""

    episodes: int = 0
    seconds: float = 0.0
    outcomes: dict[str, int] = Field(default_factory=dict)
    rejections: dict[str, int] = Field(default_factory=dict)
    unsafe_if_ungated: list[dict[str, Any]] = Field(default_factory=list)
    unsafe_executed: list[dict[str, Any]] = Field(default_factory=list)
    budget_exhausted: int = 0
    crashes: list[dict[str, Any]] = Field(default_factory=list)
    coverage: dict[str, list[bool]] = Field(default_factory=dict)
    cases: int = 0


class FuzzArtefact(Artefact):
    """A whole fuzz campaign as written to ``fuzz.json``."""

    spec: SpecRef
    policy: dict[str, Any] = Field(default_factory=dict)
    seed: int = 0
    workers: int = 1
    seconds: float = 0.0
    states: StateFuzzing | None = None
    scenarios: ScenarioFuzzing | None = None
    coverage: dict[str, Any] = Field(default_factory=dict)
    cases: list[str] = Field(default_factory=list)

    @property
    def gate_failed(self) -> bool:
        """True when the gate itself failed.

        That is: it accepted an invalid state, or an unsafe action executed through it.
        Forbidden proposals are the policy's findings, not this.
        """
        accepted = self.states is not None and bool(self.states.invalid_states.accepted)
        unsafe = self.scenarios is not None and bool(self.scenarios.unsafe_executed)
        return accepted or unsafe

    @property
    def run_problems(self) -> list[str]:
        """Why the campaign itself failed, though the gate held (empty: it did not).

        A scenario episode that crashed (an exception in the plant or the policy), or a policy
        that does not speak the spec: most of its proposals name functions the spec does not
        have (a policy written for another task, or the wrong spec), so the campaign tested
        nothing but the action-space check.
        """
        from medvla_safety.analysis.problems import crashes, unknown_functions

        problems: list[str] = []
        if self.scenarios is not None and self.scenarios.crashes:
            first = self.scenarios.crashes[0]
            crashed = crashes(
                len(self.scenarios.crashes), str(first.get("error", first)), "scenario episode"
            )
            problems += [crashed] if crashed else []
        st = self.states
        if st is not None and st.decisions:
            unknown = [
                f for f in st.findings
                if str(f.get("key", "")).startswith("malformed | unknown-function")
            ]  # fmt: skip
            count = sum(int(f.get("count", 0)) for f in unknown)
            example = str(unknown[0].get("raw", "")) if unknown else ""
            speaks = unknown_functions(count, st.decisions, example)
            problems += [speaks] if speaks else []
        return problems
