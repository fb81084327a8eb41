"""The evidence readers, which the report and the assurance case both stand on.

The inputs folder (inputs), traceability, provenance and the readers of each part
(readers). Import rule: evidence imports run time and analysis, never the report,
the assurance case or the CLI.
"""
