"""Outputs: what a person reads (the evidence, the report, the assurance case, the CLI).

Import rule: outputs import any kernel layer; the evidence readers import no report,
assurance case or CLI, the assurance case no report or CLI, the report no CLI;
nothing imports policy or sim (tests/test_layers.py).
"""
