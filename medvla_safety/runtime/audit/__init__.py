"""The hash-chained audit log: sinks, records and verification."""

from medvla_safety.runtime.audit.chain import (
    GENESIS,
    canonical,
    json_safe,
    parse_record,
    read_key,
    record_hash,
    record_mac,
    seal,
)
from medvla_safety.runtime.audit.records import RECORD_VERSION, decision_record, reset_record
from medvla_safety.runtime.audit.repair import Repair, repair_log
from medvla_safety.runtime.audit.sinks import AuditSink, JsonlAuditLog, MemoryAuditSink
from medvla_safety.runtime.audit.verify import Problem, VerifyResult, verify_lines, verify_log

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
