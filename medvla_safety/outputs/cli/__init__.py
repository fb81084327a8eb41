"""The ``medvla-safety`` command line: a module per command group, plugins by entry point.

Exit codes (:class:`~medvla_safety.outputs.cli.app.ExitCode`): 0 all good, 1 a check failed, 2 a
proof
is UNKNOWN, 3 a spec error, 64 a bad option value.
"""

from medvla_safety.outputs.cli.app import ExitCode
from medvla_safety.outputs.cli.main import app, main
from medvla_safety.outputs.cli.plugins import COMMAND_GROUP, register_plugins

__all__ = ["COMMAND_GROUP", "ExitCode", "app", "main", "register_plugins"]
