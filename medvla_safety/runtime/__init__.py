"""Run time: what a controller that embeds the gate needs, and nothing else.

The spec, the expressions, the gate, the audit log, the shield, the loop and the
trials protocol. Import rule: run time imports only the foundations
(medvla_safety.errors, canonical, artefact, _z3) and itself; never analysis, outputs,
policy or sim (tests/test_layers.py).
"""
