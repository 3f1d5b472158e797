"""prb_estimator.core.diagnostics.Status ↔ diagnostic_msgs."""
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from prb_estimator.core.diagnostics import Status


def status_to_msg(status: Status) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=bytes([int(status.level)]), name=status.name, message=status.message,
        hardware_id=status.hardware_id,
        values=[KeyValue(key=k, value=v) for k, v in status.values.items()])


def msg_to_status(msg: DiagnosticStatus) -> Status:
    level = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) else int(msg.level)
    return Status(name=msg.name, hardware_id=msg.hardware_id, level=int(level),
                  message=msg.message, values={kv.key: kv.value for kv in msg.values})


def array_msg(statuses, stamp) -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [status_to_msg(s) for s in statuses]
    return arr
