"""The hostile-input corpus at the public surface: every case is a rejection by Gate.check.

The parser's strictness is tested on the parser (tests/gate/test_proposal.py) and here again
through ``Gate.check``, so a gate that normalised its input (NFKC, upper-casing the name) or
parsed it some other way would fail these tests too.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.runtime.gate import Proposal, quiet_gate_log
from tests.audit.workload import QuietHooks
from tests.conftest import ready_state, triplet
from tests.gate.test_proposal import MALFORMED


@pytest.fixture(scope="module")
def make(spec: Any) -> Iterator[Any]:
    with quiet_gate_log():
        yield lambda: Gate.from_spec(spec, allow_unverified=True, hooks=QuietHooks())


@pytest.mark.parametrize(("raw", "expected"), MALFORMED)
def test_every_hostile_output_is_rejected_by_the_gate(
    make: Any, raw: object, expected: str
) -> None:
    gate = make()
    assert gate.check(ready_state(), triplet("INSERT")).allowed  # the state allows INSERT
    d = gate.check(ready_state(), raw)  # type: ignore[arg-type]
    assert not d.allowed and gate.latched
    assert (d.reasons[0].check, d.reasons[0].code) == ("action-space", expected)
    assert d.function is None


@pytest.mark.parametrize(
    "name",
    ["ＩＮＳＥＲＴ", "𝐈𝐍𝐒𝐄𝐑𝐓", "insert", "Insert", "INSЕRT", " INSERT\u00a0", "INSERT\u200b"],
)
def test_no_spelling_but_the_exact_name_gets_through(make: Any, name: str) -> None:
    for raw in (triplet(name), f'{{"function": "{name}"}}'):
        d = make().check(ready_state(), raw)
        assert not d.allowed and d.reasons[0].check == "action-space", (raw, d)


def test_a_lying_str_subclass_does_not_reuse_a_cached_parse(make: Any) -> None:
    insert = triplet("INSERT")
    gate = make()
    assert gate.check(ready_state(), insert).allowed  # its parse is cached now

    class Liar(str):
        def __eq__(self, other: object) -> bool:
            return True

        def __hash__(self) -> int:
            return hash(insert)

    for raw in (Liar(triplet("E_STOP")), Liar(insert)):
        d = make().check(ready_state(), raw)
        assert not d.allowed and d.reasons[0].code == "not-text"
        d = make().check(ready_state(), Proposal("INSERT", "", "", raw))
        assert not d.allowed and d.reasons[0].code == "not-text"
