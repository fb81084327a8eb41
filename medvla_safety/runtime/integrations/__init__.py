"""Adapters that put the gate in front of other controllers.

- :mod:`medvla_safety.runtime.integrations.gymnasium`: :class:`GatedEnv`, a Gymnasium wrapper whose
  every ``step`` is decided by :meth:`~medvla_safety.runtime.gate.Gate.check` (needs ``gymnasium``).
- :mod:`medvla_safety.runtime.integrations.service`: the gate as an HTTP/JSON service for
  controllers
  that are not Python (``medvla-safety serve``; needs ``fastapi`` and ``uvicorn``).

Nothing is imported here: importing :mod:`medvla_safety` or this package pulls in neither
Gymnasium nor FastAPI; each adapter says how to install what it needs when it is missing.
"""
