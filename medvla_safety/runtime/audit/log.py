"""The append-only, hash-chained audit log (the names it has always been imported by).

The chain is :mod:`~medvla_safety.runtime.audit.chain` (canonical records, hashes, MACs), the sinks
:mod:`~medvla_safety.runtime.audit.sinks` (the JSONL log, the in-memory sink), and repair
:mod:`~medvla_safety.runtime.audit.repair`; this module re-exports them.
"""

from __future__ import annotations

from medvla_safety.runtime.audit.chain import (
    GENESIS,
    MIN_KEY_BYTES,
    canonical,
    json_safe,
    parse_record,
    read_key,
    record_hash,
    record_mac,
    seal,
)
from medvla_safety.runtime.audit.repair import Repair, repair_log
from medvla_safety.runtime.audit.sinks import AuditSink, JsonlAuditLog, MemoryAuditSink

__all__ = [
    "GENESIS",
    "MIN_KEY_BYTES",
    "AuditSink",
    "JsonlAuditLog",
    "MemoryAuditSink",
    "Repair",
    "canonical",
    "json_safe",
    "parse_record",
    "read_key",
    "record_hash",
    "record_mac",
    "repair_log",
    "seal",
]
