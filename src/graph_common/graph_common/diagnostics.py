"""/diagnostics messages (diagnostic_msgs), built the same way by every node of the graph.

Each node reports one DiagnosticStatus per thing it watches, named '<node>: <thing>', with its
numbers as key/value strings; rqt_robot_monitor and Foxglove show them as they are.
"""
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK, WARN, ERROR, STALE = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE


def key_values(values: dict) -> list:
    return [KeyValue(key=str(key), value=str(value)) for key, value in values.items()]


def diagnostic_status(name: str, level, message: str, values: dict, hardware_id: str = '') -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=key_values(values))


def diagnostic_array(stamp, *statuses) -> DiagnosticArray:
    array = DiagnosticArray(status=list(statuses))
    array.header.stamp = stamp
    return array
