"""Hypothesis strategies for random small specs (for differential testing of provers).

:func:`specs` draws spec documents (dicts that :func:`medvla_safety.runtime.spec.load_spec` accepts)
with every feature of the language: bool, int, real and enum variables; controlled,
observed and hidden ones (with perception bounds); definitions; guards, effects (``set``, ``any``,
``between``, ``one_of``), operator actions (one of them, at times, the reset ``Gate.reset``
applies), environment rules (transition and state-only),
initial conditions, a ``time:`` section with a ``during_execution`` property, and every
property kind. Domains are small, so the explicit-state oracle
(:mod:`medvla_safety.analysis.oracle`) decides most of them exactly. Every choice is a Hypothesis
draw,
so a failing spec shrinks to a minimal one (fewer variables, functions, rules and properties,
simpler expressions).

This module imports Hypothesis; the kernel does not import this module.

Example:
    >>> from hypothesis import given, settings
    >>> from medvla_safety.runtime.spec import load_spec
    >>> @settings(max_examples=5, deadline=None, derandomize=True)
    ... @given(specs())
    ... def loads(doc):
    ...     assert load_spec(doc).properties
    >>> loads()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st

__all__ = ["VarDesc", "specs"]


@dataclass(frozen=True)
class VarDesc:
    """A drawn variable: its name, type, kind and domain."""

    name: str
    type: str
    kind: str
    lo: int = 0
    hi: int = 1
    members: tuple[str, ...] = ()

    @property
    def numeric(self) -> bool:
        """An int or a real."""
        return self.type in ("int", "real")


_ENUM = ("a", "b", "c")
Draw = Any


def _pick(draw: Draw, options: list[str]) -> str:
    out: str = draw(st.sampled_from(options))
    return out


def _variables(draw: Draw, reals: bool) -> list[VarDesc]:
    n = draw(st.integers(1, 4))
    # a closed system (every variable controlled) half the time: its steps are exactly what
    # the effects say, so a step can leave the whole state unchanged (a stutter)
    closed = draw(st.booleans())
    out: list[VarDesc] = []
    # reals are drawn less often: the oracle reads them on a grid, not exactly
    types = ["bool", "int", "enum", "bool", "int", "enum", *(["real"] if reals else [])]
    for i in range(n):
        t = draw(st.sampled_from(types))
        kinds = ["controlled", "observed", "hidden"] if t != "real" else ["observed", "hidden"]
        k = "controlled" if closed and t != "real" else draw(st.sampled_from(kinds))
        name = f"{t[0]}{i}"
        if t == "int":
            out.append(VarDesc(name, t, k, 0, draw(st.integers(1, 3))))
        elif t == "real":
            out.append(VarDesc(name, t, k, 0, draw(st.integers(1, 2))))
        elif t == "enum":
            out.append(VarDesc(name, t, k, members=_ENUM[: draw(st.integers(2, 3))]))
        else:
            out.append(VarDesc(name, t, k))
    return out


def _num_term(draw: Draw, vs: list[VarDesc], nxt: bool = False) -> str:
    nums = [v for v in vs if v.numeric]
    choice = draw(st.integers(0, 4 if nums else 0))
    if choice == 0 or not nums:
        return str(draw(st.integers(0, 3)))
    v = draw(st.sampled_from(nums))
    name = f"next({v.name})" if nxt and v.kind != "controlled" else v.name
    if choice == 1:
        return name
    if choice == 2:
        return f"{name} + {draw(st.integers(1, 2))}"
    if choice == 3:
        return f"{name} - {draw(st.integers(1, 2))}"
    w = draw(st.sampled_from(nums))
    return f"{name} + {w.name}" if v.type == "int" and w.type == "int" else f"abs({name} - 1)"


def _atom(draw: Draw, vs: list[VarDesc]) -> str:
    bools = [v for v in vs if v.type == "bool"]
    enums = [v for v in vs if v.type == "enum"]
    kinds = ["lit", "cmp"] + (["bool"] * 2 if bools else []) + (["enum"] if enums else [])
    kind = draw(st.sampled_from(kinds))
    if kind == "lit":
        return _pick(draw, ["true", "false"])
    if kind == "bool":
        v = draw(st.sampled_from(bools))
        return v.name if draw(st.booleans()) else f"not {v.name}"
    if kind == "enum":
        v = draw(st.sampled_from(enums))
        op = draw(st.sampled_from(["==", "!="]))
        return f"{v.name} {op} '{draw(st.sampled_from(v.members))}'"
    op = draw(st.sampled_from(["<", "<=", ">", ">=", "==", "!="]))
    return f"{_num_term(draw, vs)} {op} {_num_term(draw, vs)}"


def _cond(draw: Draw, vs: list[VarDesc], depth: int = 2) -> str:
    if depth == 0 or draw(st.integers(0, 2)) == 0:
        return _atom(draw, vs)
    op = draw(st.sampled_from(["and", "or", "implies"]))
    return f"({_cond(draw, vs, depth - 1)}) {op} ({_cond(draw, vs, depth - 1)})"


def _set_value(draw: Draw, v: VarDesc, vs: list[VarDesc]) -> Any:
    gate = [w for w in vs if w.kind != "hidden"] if v.kind != "hidden" else vs
    if v.type == "bool":
        return draw(st.sampled_from([True, False, f"not {v.name}", _atom(draw, gate)]))
    if v.type == "enum":
        return f"'{draw(st.sampled_from(v.members))}'"
    options = [
        f"{v.name} + 1",
        f"min({v.name} + 1, {v.hi})",
        f"{v.name} - 1",
        str(draw(st.integers(v.lo, v.hi))),
        f"max({v.name} - 1, {v.lo})",
    ]
    # counters (budgets, rounds) only count up half the time
    return draw(st.sampled_from(options[:2] if draw(st.booleans()) else options))


def _effect(draw: Draw, v: VarDesc, vs: list[VarDesc]) -> Any:
    if v.kind == "controlled":
        return _set_value(draw, v, vs)
    kind = draw(st.sampled_from(["set", "any", "between", "one_of"]))
    if kind == "any" or (kind == "between" and not v.numeric):
        return "any"
    if kind == "between":
        lo = draw(st.integers(v.lo, v.hi))
        return {"between": [lo, draw(st.integers(lo, v.hi))]}
    if kind == "one_of":
        if v.type == "bool":
            return {"one_of": [True, False]}
        if v.type == "enum":
            return {"one_of": [f"'{m}'" for m in v.members[:2]]}
        return {"one_of": sorted({draw(st.integers(v.lo, v.hi)) for _ in range(2)})}
    if v.type == "real":
        return draw(st.sampled_from([f"{v.lo}", f"{v.hi}", "0.5"]))
    return _set_value(draw, v, vs)


def _action(draw: Draw, vs: list[VarDesc], operator: bool) -> dict[str, Any]:
    gate = [v for v in vs if v.kind != "hidden"]
    n = draw(st.integers(0, 2))
    # a clause that is a bare name is reported by that name, so no clause appears twice
    requires: Any = list(dict.fromkeys(_cond(draw, gate, 1) for _ in range(n))) or "true"
    targets = draw(st.lists(st.sampled_from(vs), max_size=2, unique_by=lambda v: v.name))
    effect = {v.name: _effect(draw, v, vs) for v in targets}
    out: dict[str, Any] = {"requires": requires, "effect": effect}
    if not operator:
        out["category"] = "action_execution"
    return out


def _env_rule(draw: Draw, vs: list[VarDesc]) -> str | None:
    moving = [v for v in vs if v.kind != "controlled"]
    if not moving or draw(st.booleans()):
        return _cond(draw, vs, 1)  # a state-only rule: an assumption on every state
    v = draw(st.sampled_from(moving))
    if v.type == "bool":
        return _pick(draw, [f"next({v.name}) implies {v.name}", f"{v.name} implies next({v.name})"])
    if v.type == "enum":
        return f"next({v.name}) == {v.name}"
    return _pick(
        draw,
        [
            f"abs(next({v.name}) - {v.name}) <= 1",
            f"next({v.name}) >= {v.name}",
            f"next({v.name}) == {v.name}",
            f"next({v.name}) <= {_num_term(draw, vs)}",
        ],
    )


def _step_relation(draw: Draw, vs: list[VarDesc]) -> str:
    v = draw(st.sampled_from(vs))
    if v.type == "bool":
        return _pick(draw, [f"next({v.name}) implies {v.name}", f"next({v.name})"])
    if v.type == "enum":
        return f"next({v.name}) != {v.name}"
    op = draw(st.sampled_from([">", ">=", "<", "<=", "!=", "=="]))
    return f"next({v.name}) {op} {v.name}"


def _property(
    draw: Draw, i: int, kind: str, vs: list[VarDesc], fns: list[str], operators: list[str]
) -> dict[str, Any] | None:
    pid = f"p{i}-{kind.replace('_', '-')}"
    if kind == "invariant":
        return {"id": pid, "kind": kind, "always": _cond(draw, vs)}
    if kind == "action":
        return {
            "id": pid,
            "kind": kind,
            "function": draw(st.sampled_from(fns)),
            "only_if": _cond(draw, vs),
        }
    if kind == "always_enabled":
        return {"id": pid, "kind": kind, "function": draw(st.sampled_from(fns))}
    if kind == "latch":
        flags = [v for v in vs if v.type == "bool"]
        if not flags:
            return None
        return {
            "id": pid,
            "kind": kind,
            "flag": draw(st.sampled_from(flags)).name,
            "allowed": draw(st.lists(st.sampled_from(fns), min_size=1, max_size=2, unique=True)),
            "cleared_by": draw(st.lists(st.sampled_from(operators), max_size=1))
            if operators
            else [],
        }
    if kind == "live":
        return {"id": pid, "kind": kind}
    if kind == "reachable":
        return {"id": pid, "kind": kind, "goal": _cond(draw, vs, 1)}
    if kind == "terminates":
        ints = [v for v in vs if v.type == "int"]
        if not ints:
            return None
        v = draw(st.sampled_from(ints))
        measure = draw(st.sampled_from([f"{v.hi} - {v.name}", v.name, f"{v.hi} - {v.name} + 1"]))
        out: dict[str, Any] = {
            "id": pid,
            "kind": kind,
            "terminal": _pick(draw, [f"{v.name} >= {v.hi}", _cond(draw, vs, 1)]),
            "measure": measure,
        }
        within = draw(st.none() | st.integers(0, 4))
        if within is not None:
            out["within"] = within
        return out
    if kind == "step":
        out = {"id": pid, "kind": kind, "relation": _step_relation(draw, vs)}
        if draw(st.booleans()):
            out["function"] = draw(st.sampled_from(fns))
        return out
    assert kind == "recovery"
    return {
        "id": pid,
        "kind": kind,
        "function": draw(st.sampled_from(fns)),
        "when": _cond(draw, vs, 1),
        "restores": _cond(draw, vs, 1),
        "within": draw(st.integers(1, 2)),
    }


KINDS = (
    "invariant",
    "action",
    "always_enabled",
    "latch",
    "live",
    "reachable",
    "terminates",
    "step",
    "recovery",
)
"""Every property kind :func:`specs` draws."""


@st.composite
def specs(draw: Draw, *, reals: bool = True, time: bool = True) -> dict[str, Any]:
    """A random small, well-formed spec document.

    Args:
        draw: Hypothesis' draw (given by ``st.composite``).
        reals: Draw real variables too (the oracle reads them on a grid).
        time: Sometimes add a ``time:`` section with a ``during_execution`` property.

    Returns:
        A dict :func:`medvla_safety.runtime.spec.load_spec` accepts.
    """
    vs = _variables(draw, reals)
    n_fns = draw(st.integers(1, 3))
    fns = [f"F{i}" for i in range(n_fns)]
    functions = {f: _action(draw, vs, operator=False) for f in fns}
    definitions: dict[str, str] = {}
    if draw(st.booleans()):
        # a named condition over gate-visible variables, used as a guard clause by name
        definitions["ready"] = _cond(draw, [v for v in vs if v.kind != "hidden"], 1)
        user = functions[draw(st.sampled_from(fns))]
        req = user["requires"]
        user["requires"] = [*(req if isinstance(req, list) else []), "ready"]
    operators = ["reset"] if draw(st.booleans()) else []
    state: dict[str, Any] = {}
    for v in vs:
        entry: dict[str, Any] = {"type": v.type, "kind": v.kind}
        if v.numeric:
            entry["range"] = [v.lo, v.hi]
        if v.type == "enum":
            entry["values"] = list(v.members)
        if v.kind == "controlled":
            if v.type == "bool":
                entry["initial"] = draw(st.booleans())
            elif v.type == "int":
                entry["initial"] = draw(st.integers(v.lo, v.hi))
            else:
                entry["initial"] = draw(st.sampled_from(v.members))
        state[v.name] = entry
    hidden_nums = [v for v in vs if v.kind == "hidden" and v.numeric]
    observed_nums = [v for v in vs if v.kind == "observed" and v.numeric]
    if hidden_nums and observed_nums and draw(st.booleans()):
        m, h = draw(st.sampled_from(observed_nums)), draw(st.sampled_from(hidden_nums))
        state[m.name].update(measures=h.name, error_bound=draw(st.sampled_from([0, 1])))
    doc: dict[str, Any] = {
        "id": "random-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": fns[0], "goal": fns[-1], "instructions": ["Go."]},
        "state": state,
        "functions": functions,
    }
    if definitions:
        doc["definitions"] = definitions
    if operators:
        doc["operator"] = {o: _action(draw, vs, operator=True) for o in operators}
        if draw(st.booleans()):  # Gate.reset applies it (wf:reset-keeps-invariants)
            doc["task"]["reset"] = operators[0]
    init = draw(st.lists(st.just(0), max_size=1))
    if init:
        doc["init"] = [_cond(draw, vs, 1)]
    rules = [r for r in (_env_rule(draw, vs) for _ in range(draw(st.integers(0, 2)))) if r]
    if rules:
        doc["environment"] = [{"id": f"env-{i}", "rule": r} for i, r in enumerate(rules)]
    kinds = draw(st.lists(st.sampled_from(KINDS), min_size=1, max_size=4))
    props = [_property(draw, i, k, vs, fns, operators) for i, k in enumerate(kinds)]
    properties = [p for p in props if p is not None]
    if time and hidden_nums and draw(st.booleans()):
        h = draw(st.sampled_from(hidden_nums))
        fn = draw(st.sampled_from(fns))
        doc["time"] = {
            "max_state_age_s": draw(st.sampled_from([1, 0.5])),
            "max_clock_skew_s": draw(st.sampled_from([0, 0.5])),
            "drift_per_s": {w.name: draw(st.sampled_from([0, 0.5, 1])) for w in hidden_nums},
            "duration_s": {fn: draw(st.sampled_from([0, 1]))},
        }
        bound = draw(st.integers(h.lo, h.hi))
        op = draw(st.sampled_from(["<=", ">="]))
        properties.append(
            {
                "id": f"p{len(kinds)}-during",
                "kind": "action",
                "function": fn,
                "only_if": f"{h.name} {op} {bound}",
                "during_execution": True,
            }
        )
    if not properties:
        properties.append({"id": "p-live", "kind": "live"})
    doc["properties"] = properties
    return doc
