"""What trace validation reports: the first divergence from the proved system, or none."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["ConformResult", "Divergence"]


class Divergence(BaseModel):
    """The first record where the log leaves the proved system.

    Attributes:
        line: The record's 1-based line in the log.
        seq: Its sequence number, when it has one.
        rule: Which rule it breaks (``guard``, ``effect``, ``environment``, ``time``,
            ``halt``, ``latch``, ``reset``, ``continuation``, ``state``, ``invariant``).
        expected: What the proved system requires there.
        found: What the log holds.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    line: int
    seq: int | None
    rule: str
    expected: str
    found: str

    def __str__(self) -> str:
        at = f"line {self.line}" + (f" (seq {self.seq})" if self.seq is not None else "")
        return f"{at}: {self.rule}: expected {self.expected}; found {self.found}"


class ConformResult(BaseModel):
    """What checking a log against a spec found.

    Attributes:
        ok: True when every record is a step of the proved system.
        log: The log's path.
        spec_id: The spec's id.
        spec_sha256: The spec's canonical hash (every record names it).
        records: Records read (up to and including the divergent one).
        decisions: Decision records among them.
        allowed: Allowed decisions among them (each checked as a step of the spec).
        resets: Reset and restart records among them.
        continuations: Continuation records among them.
        divergence: The first divergent record, or None.
        unchecked: What the log does not let be checked (an old record version, lost
            records), so it is said, not passed silently.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    ok: bool
    log: str
    spec_id: str
    spec_sha256: str
    records: int
    decisions: int
    allowed: int
    resets: int
    continuations: int
    divergence: Divergence | None = None
    unchecked: tuple[str, ...] = ()
