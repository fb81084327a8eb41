"""Why a guard is false: one reason per failing conjunct, each with the values it read.

A guard is the conjunction of its clauses' conjuncts, so the false conjuncts are exactly why
it is false. The tables are compiled once per function, when the gate is built.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from medvla_safety.runtime.expr.compile import compile_predicate, define_function
from medvla_safety.runtime.expr.reference import conjuncts, reads
from medvla_safety.runtime.expr.text import show_value, to_text
from medvla_safety.runtime.gate.decision import Check, Reason, make_reason
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Conjunct", "GuardExplainer"]


@dataclass(frozen=True)
class Conjunct:
    """One conjunct of a guard: its label, its text, its compiled test and what it reads."""

    label: str
    condition: str
    holds: Callable[[Mapping[str, Any]], bool]
    variables: tuple[str, ...]

    def message(self, function: str, state: Mapping[str, Any]) -> str:
        """The reason's text: what ``function`` requires, and the values it read."""
        shown = ", ".join(f"{k} = {show_value(state[k])}" for k in self.variables if k in state)
        return f"{function} requires {self.condition}" + (f" ({shown})" if shown else "")


def _message_of(function: str, c: Conjunct) -> Callable[[Mapping[str, Any]], str]:
    """``c.message(function, s)``, generated as one expression.

    For a plain dict ``s`` holding every variable ``c`` reads; anything else takes the method.
    """
    prefix = c.message(function, {})  # what it requires (no variable read)
    namespace: dict[str, Any] = {"_sv": show_value, "_c": c, "_f": function, "_p": prefix}
    if not c.variables:
        source = "def message(s):\n    return _p\n"
    else:
        pieces = []
        for i, k in enumerate(c.variables):
            namespace[f"_k{i}"] = k
            namespace[f"_t{i}"] = ("" if i == 0 else ", ") + f"{k} = "
            pieces.append(f"_t{i} + _sv(s[_k{i}])")
        source = (
            "def message(s):\n"
            "    if type(s) is dict:\n"
            "        try:\n"
            f"            return _p + ' (' + {' + '.join(pieces)} + ')'\n"
            "        except KeyError:\n"
            "            pass\n"
            "    return _c.message(_f, s)\n"
        )
    fn: Callable[[Mapping[str, Any]], str] = define_function(
        "message", source, namespace, label=f"why-{c.label}"
    )
    return fn


def _entry(function: str, c: Conjunct) -> tuple[Any, Any, str, Reason]:
    clause = f"{c.label}: {c.condition}"
    brief = Reason(Check.GUARD, "precondition-false", c.message(function, {}), clause)
    return c.holds, _message_of(function, c), clause, brief


class GuardExplainer:
    """The reasons a function's guard is false in a state.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec("electrode-implantation-v1")
        >>> why = GuardExplainer(spec).reasons("INSERT", spec.example_state())
        >>> why[0].clause
        'INSERT.vision_ready: camera_ok'
    """

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.tables: dict[str, tuple[Conjunct, ...]] = {
            name: self._table(name) for name in spec.function_names
        }
        # per function: (test, message, clause, brief) of each conjunct, the message generated
        # once; brief is the reason without the values read, made once
        self._fast: dict[str, tuple[tuple[Any, Any, str, Reason], ...]] = {
            name: tuple(_entry(name, c) for c in table) for name, table in self.tables.items()
        }

    def _table(self, function: str) -> tuple[Conjunct, ...]:
        table = []
        for clause in self.spec.functions[function].clauses:
            for node, path in conjuncts(clause.expr):
                inner = "/".join(path[1:] if path and path[0] == clause.id else path)
                label = f"{function}.{clause.id}" + (f"/{inner}" if inner else "")
                table.append(Conjunct(label, to_text(node), compile_predicate(node), reads(node)))
        return tuple(table)

    def reasons(
        self,
        function: str,
        state: Mapping[str, Any],
        all_reasons: bool = True,
        values: bool = True,
    ) -> tuple[Reason, ...]:
        """A reason for every false conjunct of ``function``'s guard; never empty.

        With ``all_reasons=False`` only the first false conjunct is reported (faster). With
        ``values=False`` a reason says what the conjunct requires but not the values it read
        (faster still: the same clause, no text formatted).
        """
        out = []
        for holds, message, clause, brief in self._fast[function]:
            if not holds(state):
                if values:
                    reason = make_reason(Check.GUARD, "precondition-false", message(state), clause)
                else:
                    reason = brief
                out.append(reason)
                if not all_reasons:
                    break
        if not out:  # cannot happen when the guard is false, but never reject without a reason
            out.append(Reason(Check.GUARD, "precondition-false", f"{function}'s guard is false"))
        return tuple(out)
