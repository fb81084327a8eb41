"""The hash-chained audit log: sinks, records and verification."""

from medvla_safety.audit.log import (
    GENESIS,
    AuditSink,
    JsonlAuditLog,
    MemoryAuditSink,
    Repair,
    canonical,
    json_safe,
    parse_record,
    read_key,
    record_hash,
    record_mac,
    repair_log,
    seal,
)
from medvla_safety.audit.records import RECORD_VERSION, decision_record, reset_record
from medvla_safety.audit.verify import Problem, VerifyResult, verify_lines, verify_log

__all__ = [
    "GENESIS",
    "RECORD_VERSION",
    "AuditSink",
    "JsonlAuditLog",
    "MemoryAuditSink",
    "Problem",
    "Repair",
    "VerifyResult",
    "canonical",
    "decision_record",
    "json_safe",
    "parse_record",
    "read_key",
    "record_hash",
    "record_mac",
    "repair_log",
    "reset_record",
    "seal",
    "verify_lines",
    "verify_log",
]
