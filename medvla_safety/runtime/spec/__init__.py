"""Task specs: the YAML document, its pydantic models, and the checked :class:`Spec`."""

from medvla_safety.runtime.spec.compiled import (
    Assumption,
    Clause,
    Effect,
    EnvRule,
    Function,
    Property,
    Spec,
    Timing,
    Variable,
    canonical_hash,
    canonical_json,
)
from medvla_safety.runtime.spec.compiler import compile_spec
from medvla_safety.runtime.spec.load import builtin_specs, load_spec, load_spec_text
from medvla_safety.runtime.spec.model import SPEC_SCHEMA_VERSION, SpecModel, TaskModel
from medvla_safety.runtime.spec.ref import SpecRef
from medvla_safety.runtime.spec.task import Task

__all__ = [
    "SPEC_SCHEMA_VERSION",
    "Assumption",
    "Clause",
    "Effect",
    "EnvRule",
    "Function",
    "Property",
    "Spec",
    "SpecModel",
    "SpecRef",
    "Task",
    "TaskModel",
    "Timing",
    "Variable",
    "builtin_specs",
    "canonical_hash",
    "canonical_json",
    "compile_spec",
    "load_spec",
    "load_spec_text",
]
