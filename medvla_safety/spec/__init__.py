"""Task specs: the YAML document, its pydantic models, and the checked :class:`Spec`."""

from medvla_safety.spec.compiled import (
    Action,
    Assumption,
    Clause,
    Effect,
    EnvRule,
    Property,
    Spec,
    Variable,
    canonical_hash,
    canonical_json,
    compile_spec,
)
from medvla_safety.spec.load import builtin_specs, load_spec, load_spec_text
from medvla_safety.spec.model import SpecModel

__all__ = [
    "Action",
    "Assumption",
    "Clause",
    "Effect",
    "EnvRule",
    "Property",
    "Spec",
    "SpecModel",
    "Variable",
    "builtin_specs",
    "canonical_hash",
    "canonical_json",
    "compile_spec",
    "load_spec",
    "load_spec_text",
]
