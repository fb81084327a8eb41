"""The assurance case as a typed GSN model, and the one place its statuses are computed.

A case is a set of GSN nodes (goals, strategies, solutions, contexts, assumptions,
justifications) joined by ``supported_by`` and ``in_context_of``. Every solution carries the
:class:`Evidence` it stands for; the status of every node follows from the evidence alone, by
these rules (each has a test in ``tests/assurance/test_model.py``):

1. A solution supports its goal only when its evidence is ``ok`` *and* is about this case's
   spec (the same sha256). Evidence that is missing, failed, UNKNOWN or stale never supports.
2. A goal or strategy with nothing under it is **undeveloped**.
3. A goal or strategy all of whose children are solutions that do not support it is
   **undeveloped** too: nothing checked stands under it.
4. A goal or strategy is **supported** only when it has children and every one is supported;
   otherwise (some developed child is not supported) it is **unsupported**.

Undeveloped and unsupported nodes are drawn red; only supported ones may be read as
satisfied. Contexts, assumptions and justifications have no status (they are not claims that
evidence supports).

Example:
    >>> ref = SpecRef(id="x-v1", version="1.0.0", sha256="a" * 64)
    >>> ok = Evidence(kind="proof", state="ok", summary="PROVED", spec_sha256="a" * 64)
    >>> case = AssuranceCase(spec=ref, root="G1", nodes=[
    ...     Node(id="G1", type="Goal", text="x holds", supported_by=("Sn1",)),
    ...     Node(id="Sn1", type="Solution", text="proof", evidence=ok)])
    >>> case.status("G1").value
    'supported'
"""

from __future__ import annotations

from collections.abc import Iterator
from enum import StrEnum
from functools import cached_property
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from medvla_safety.errors import MedVLAError
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "AssuranceCase",
    "AssuranceError",
    "Evidence",
    "EvidenceKind",
    "EvidenceState",
    "Node",
    "NodeType",
    "Status",
    "gsn_type",
]

EvidenceState = Literal["ok", "missing", "failed", "unknown", "stale"]
"""What became of one piece of evidence: only ``ok`` can support a claim."""

EvidenceKind = Literal[
    "proof", "recheck", "tests", "fuzz", "mutants", "wf", "strength", "campaign", "trials"
]

NodeType = Literal["Goal", "Strategy", "Solution", "Context", "Assumption", "Justification"]

PREFIXES: dict[str, str] = {
    "Goal": "G",
    "Strategy": "S",
    "Solution": "Sn",
    "Context": "C",
    "Assumption": "A",
    "Justification": "J",
}
"""The id prefix gsn2x reads each node type from."""

_CLAIMS = ("Goal", "Strategy")
_SUPPORTERS: dict[str, tuple[str, ...]] = {
    "Goal": ("Goal", "Strategy", "Solution"),
    "Strategy": ("Goal", "Strategy", "Solution"),
}
_CONTEXTS = ("Context", "Assumption", "Justification")


class AssuranceError(MedVLAError):
    """An assurance case that is not a well-formed GSN argument, or cannot be built."""


class Status(StrEnum):
    """A claim's standing. Only SUPPORTED may be read as satisfied."""

    SUPPORTED = "supported"
    UNSUPPORTED = "unsupported"
    UNDEVELOPED = "undeveloped"


class Evidence(BaseModel):
    """One checked piece of evidence: what it is, where it came from, and what became of it.

    Attributes:
        kind: What sort of evidence (a proof verdict, the cvc5 re-check, tests, ...).
        state: ``ok`` or why it does not count (missing, failed, unknown, stale).
        summary: One line for people (``PROVED by k-induction at k=1``).
        reason: Why it does not count (empty when ``ok``).
        source: The file it was read from, relative to the evidence folder.
        sha256: The sha256 of that file (or the certificate's content hash).
        spec_sha256: The spec the evidence is about, as the file records it; None for
            evidence that names no spec (a junit report).
        command: The command that makes (or remakes) it.
    """

    model_config = ConfigDict(frozen=True)

    kind: EvidenceKind
    state: EvidenceState
    summary: str = ""
    reason: str = ""
    source: str = ""
    sha256: str = ""
    spec_sha256: str | None = None
    command: str = ""


class Node(BaseModel):
    """One GSN element.

    Attributes:
        id: Unique; starts with the prefix gsn2x reads its type from (G, S, Sn, C, A, J).
        type: The GSN element type.
        text: What it says.
        supported_by: Children (goals and strategies only).
        in_context_of: Contexts, assumptions and justifications (goals and strategies only).
        evidence: What a solution stands for (solutions only, and every solution has one).
        clause: The IEC 62304 / ISO 14971 clauses the node answers to, for people.
    """

    model_config = ConfigDict(frozen=True)

    id: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_.-]*$")
    type: NodeType
    text: str
    supported_by: tuple[str, ...] = ()
    in_context_of: tuple[str, ...] = ()
    evidence: Evidence | None = None
    clause: str = ""

    @model_validator(mode="after")
    def _shape(self) -> Node:
        prefix = PREFIXES[self.type]
        if not self.id.startswith(prefix) or gsn_type(self.id) != self.type:
            raise ValueError(f"{self.id}: a {self.type} id must start with {prefix!r}")
        if self.type not in _CLAIMS and (self.supported_by or self.in_context_of):
            raise ValueError(f"{self.id}: a {self.type} has no supportedBy or inContextOf")
        if (self.type == "Solution") != (self.evidence is not None):
            raise ValueError(f"{self.id}: solutions, and only solutions, carry evidence")
        for refs, what in ((self.supported_by, "supportedBy"), (self.in_context_of, "context")):
            if len(set(refs)) != len(refs):
                raise ValueError(f"{self.id}: a {what} entry is listed twice")
            if self.id in refs:
                raise ValueError(f"{self.id}: refers to itself in {what}")
        return self


def gsn_type(node_id: str) -> str | None:
    """The type gsn2x (4.3) reads from an id's prefix (Sn before S, CG/CSn are counter nodes)."""
    if node_id.startswith(("CG", "CSn")):
        return None
    if node_id.startswith("Sn"):
        return "Solution"
    return {
        "G": "Goal",
        "S": "Strategy",
        "C": "Context",
        "A": "Assumption",
        "J": "Justification",
    }.get(node_id[:1])


class AssuranceCase(BaseModel):
    """A whole GSN argument about one spec, with every node's status computed once.

    Validation refuses a case that is not a well-formed argument: duplicate ids, a reference
    to no node or of the wrong type, a cycle, a root that is not a goal, or a node the root
    does not reach.

    Attributes:
        spec: The spec the case argues about; evidence about another sha256 is stale.
        root: The top goal's id.
        nodes: Every node, in the order they are written out.
        generated: When the case was built (ISO 8601, UTC).
        seconds: How long building it took.
    """

    model_config = ConfigDict(frozen=True)

    spec: SpecRef
    root: str
    nodes: tuple[Node, ...]
    generated: str = ""
    seconds: float = 0.0

    @model_validator(mode="after")
    def _well_formed(self) -> AssuranceCase:
        ids = [n.id for n in self.nodes]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"node ids are not unique: {', '.join(dupes)}")
        by_id = {n.id: n for n in self.nodes}
        if self.root not in by_id or by_id[self.root].type != "Goal":
            raise ValueError(f"the root {self.root!r} is not a goal of the case")
        for n in self.nodes:
            for ref in n.supported_by:
                if ref not in by_id:
                    raise ValueError(f"{n.id} is supported by {ref}, which is not in the case")
                if by_id[ref].type not in _SUPPORTERS[n.type]:
                    raise ValueError(f"{n.id} cannot be supported by a {by_id[ref].type}")
            for ref in n.in_context_of:
                if ref not in by_id:
                    raise ValueError(f"{n.id} is in context of {ref}, which is not in the case")
                if by_id[ref].type not in _CONTEXTS:
                    raise ValueError(f"{n.id} cannot be in context of a {by_id[ref].type}")
        _check_acyclic(by_id)
        reached = {self.root}
        todo = [self.root]
        while todo:
            n = by_id[todo.pop()]
            for ref in (*n.supported_by, *n.in_context_of):
                if ref not in reached:
                    reached.add(ref)
                    todo.append(ref)
        stray = [i for i in ids if i not in reached]
        if stray:
            raise ValueError(f"not reached from the root {self.root}: {', '.join(stray)}")
        return self

    @cached_property
    def by_id(self) -> dict[str, Node]:
        """Every node by its id."""
        return {n.id: n for n in self.nodes}

    def evidence_counts(self, evidence: Evidence) -> bool:
        """Rule 1: evidence supports only when it is ``ok`` and about this case's spec."""
        if evidence.state != "ok":
            return False
        return evidence.spec_sha256 is None or evidence.spec_sha256 == self.spec.sha256

    def evidence_state(self, evidence: Evidence) -> EvidenceState:
        """The evidence's state as this case sees it: ``ok`` evidence of another spec is stale."""
        if evidence.state == "ok" and not self.evidence_counts(evidence):
            return "stale"
        return evidence.state

    @cached_property
    def statuses(self) -> dict[str, Status]:
        """The status of every goal, strategy and solution (rules 1–4 of the module)."""
        out: dict[str, Status] = {}

        def visit(node_id: str) -> Status:
            if node_id in out:
                return out[node_id]
            n = self.by_id[node_id]
            if n.type == "Solution":
                assert n.evidence is not None  # every solution carries evidence (validated)
                status = (
                    Status.SUPPORTED if self.evidence_counts(n.evidence) else Status.UNDEVELOPED
                )
            else:
                children = [visit(c) for c in n.supported_by]
                developed = [
                    c
                    for c, s in zip(n.supported_by, children, strict=True)
                    if self.by_id[c].type != "Solution" or s is Status.SUPPORTED
                ]
                if not developed:
                    status = Status.UNDEVELOPED
                elif all(s is Status.SUPPORTED for s in children):
                    status = Status.SUPPORTED
                else:
                    status = Status.UNSUPPORTED
            out[node_id] = status
            return status

        for n in self.nodes:
            if n.type not in _CONTEXTS:
                visit(n.id)
        return out

    def status(self, node_id: str) -> Status:
        """One node's status (goals, strategies and solutions)."""
        try:
            return self.statuses[node_id]
        except KeyError:
            raise AssuranceError(
                f"{node_id} is no goal, strategy or solution of the case"
            ) from None

    @property
    def supported(self) -> bool:
        """True only when the top goal is supported: every claim under it rests on evidence."""
        return self.status(self.root) is Status.SUPPORTED

    def gaps(self) -> list[Node]:
        """The undeveloped goals and strategies, and the solutions that do not count, in order."""
        return [
            n
            for n in self.nodes
            if n.type not in _CONTEXTS and self.statuses[n.id] is Status.UNDEVELOPED
        ]

    def why(self, node_id: str) -> str:
        """Why a node is not supported, in words (empty when it is)."""
        n = self.by_id[node_id]
        status = self.status(node_id)
        if status is Status.SUPPORTED:
            return ""
        if n.type == "Solution":
            assert n.evidence is not None
            state = self.evidence_state(n.evidence)
            if state == "stale" and n.evidence.state == "ok":
                return f"stale: made for another spec text (sha256 {n.evidence.spec_sha256})"
            return f"{state}: {n.evidence.reason}" if n.evidence.reason else state
        bad = [c for c in n.supported_by if self.statuses[c] is not Status.SUPPORTED]
        if not n.supported_by:
            return "nothing supports it"
        if status is Status.UNDEVELOPED:
            return "; ".join(self.why(c) for c in bad)
        return "not supported: " + ", ".join(bad)

    def children(self, node_id: str) -> Iterator[Node]:
        """The nodes that support ``node_id``, in order."""
        for c in self.by_id[node_id].supported_by:
            yield self.by_id[c]

    def counts(self) -> dict[str, int]:
        """How many goals, strategies and solutions have each status."""
        values = list(self.statuses.values())
        return {s.value: values.count(s) for s in Status}


def _check_acyclic(by_id: dict[str, Node]) -> None:
    """No ``supportedBy`` cycle (gsn2x check C04)."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    for start in by_id:
        if state.get(start):
            continue
        stack: list[tuple[str, Iterator[str]]] = [(start, iter(by_id[start].supported_by))]
        state[start] = 1
        while stack:
            node_id, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node_id] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                raise ValueError(f"a supportedBy cycle runs through {nxt} and {node_id}")
            if not state.get(nxt):
                state[nxt] = 1
                stack.append((nxt, iter(by_id[nxt].supported_by)))
