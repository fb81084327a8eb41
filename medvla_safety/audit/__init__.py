"""The hash-chained audit log: sinks, records and verification."""

from medvla_safety.audit.log import (
    GENESIS,
    AuditSink,
    JsonlAuditLog,
    MemoryAuditSink,
    canonical,
    json_safe,
    parse_record,
    read_key,
    record_hash,
    record_mac,
    seal,
)
from medvla_safety.audit.verify import Problem, VerifyResult, verify_lines, verify_log

__all__ = [
    "GENESIS",
    "AuditSink",
    "JsonlAuditLog",
    "MemoryAuditSink",
    "Problem",
    "VerifyResult",
    "canonical",
    "json_safe",
    "parse_record",
    "read_key",
    "record_hash",
    "record_mac",
    "seal",
    "verify_lines",
    "verify_log",
]
