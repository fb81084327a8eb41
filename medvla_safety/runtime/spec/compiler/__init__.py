"""The spec compiler: typed expressions from the document, every problem reported at once.

The sections are compiled in order over one
:class:`~medvla_safety.runtime.spec.compiler.context.CompileContext`: state (constants, variables,
definitions, init), actions, environment, properties, task.
"""

from medvla_safety.runtime.spec.compiler.build import compile_spec
from medvla_safety.runtime.spec.compiler.context import CompileContext

__all__ = ["CompileContext", "compile_spec"]
