"""Trace validation: is a logged run a path of the proved system?

:func:`conform` replays an audit log against the spec it was made under, with the plain
reference evaluator (exact arithmetic, no solver), and reports the first record where the
run left the proved system: a guard that did not hold, an effect not applied, an environment
rule broken between decisions, a stale state or one measured before the last allowed
function finished, a rejection without the halt protocol, a latch passed, a reset that did
not apply the declared operator action, a continuation outside its window.
"""

from medvla_safety.analysis.conform.check import (
    ConformResult,
    Divergence,
    conform,
    conform_records,
    declared_reset,
)

__all__ = ["ConformResult", "Divergence", "conform", "conform_records", "declared_reset"]
