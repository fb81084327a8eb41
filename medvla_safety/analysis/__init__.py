"""Analysis: what is proved and tested about a spec and a policy.

Proving, the cvc5 re-check, fuzzing, mutation analysis, the oracle, conformance of
logs, the testing kits, the executors and the proposer/plant registry. Import rule:
analysis imports the foundations, run time and itself; never outputs, policy or sim
(tests/test_layers.py).
"""
