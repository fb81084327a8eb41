"""The assurance case: a GSN argument that the spec's hazards are controlled, from the evidence.

Every leaf of the argument is checked evidence (proof verdicts bound to the certificate, the
cvc5 re-check, tests with their junit outcome, fuzz campaigns, mutation analysis, closed-loop
trials); a claim whose evidence is missing, failed, UNKNOWN or made for another spec text is
undeveloped and drawn red, never shown as satisfied.
"""

from __future__ import annotations

from medvla_safety.outputs.assurance.build import build_case
from medvla_safety.outputs.assurance.model import (
    AssuranceCase,
    AssuranceError,
    Evidence,
    Node,
    Status,
)

__all__ = ["AssuranceCase", "AssuranceError", "Evidence", "Node", "Status", "build_case"]
