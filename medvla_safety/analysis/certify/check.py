"""Run each obligation through cvc5, the second solver, as SMT-LIB 2 text."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from medvla_safety.analysis.certify.obligations import Obligation
from medvla_safety.errors import MedVLAError

__all__ = ["Answer", "cvc5_version", "run_cvc5"]


@dataclass(frozen=True)
class Answer:
    """cvc5's answer to one obligation."""

    obligation: Obligation
    answer: str
    seconds: float

    @property
    def ok(self) -> bool:
        """The answer is the one that discharges the obligation."""
        return self.answer == self.obligation.expect


def _cvc5() -> Any:
    try:
        import cvc5
    except ImportError:
        raise MedVLAError(
            "the certify step needs cvc5: pip install 'medvla-safety[certify]'"
        ) from None
    return cvc5


def cvc5_version() -> str:
    """``cvc5 1.4.2``."""
    cvc5 = _cvc5()
    tm = cvc5.TermManager()
    version = cvc5.Solver(tm).getVersion()
    text = version.decode() if isinstance(version, bytes) else str(version)
    return f"cvc5 {text}"


def run_cvc5(obligation: Obligation, timeout_ms: int = 10_000) -> Answer:
    """cvc5's answer to ``obligation``: ``sat``, ``unsat``, ``unknown`` or ``error: …``."""
    cvc5 = _cvc5()
    start = time.perf_counter()
    tm = cvc5.TermManager()
    solver = cvc5.Solver(tm)
    solver.setOption("tlimit-per", str(timeout_ms))
    symbols = cvc5.SymbolManager(tm)
    parser = cvc5.InputParser(solver, symbols)
    parser.setStringInput(
        cvc5.InputLanguage.SMT_LIB_2_6,
        obligation.script,
        obligation.id,
    )
    answer = "error: no check-sat"
    try:
        while True:
            command = parser.nextCommand()
            if command.isNull():
                break
            out = str(command.invoke(solver, symbols)).strip()
            if out:
                answer = out
    except RuntimeError as exc:  # cvc5 reports parse and type errors this way
        answer = f"error: {exc}"
    return Answer(obligation, answer, time.perf_counter() - start)
