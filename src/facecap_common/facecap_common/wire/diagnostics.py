"""``diagnostic_msgs/DiagnosticArray`` of one node status (rates, counts) on ``/diagnostics``."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .header import header

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def status_to_msg(name: str, message: str, values: dict, stamp_ns: int, *, level=OK,
                  hardware_id: str = "") -> DiagnosticArray:
    """One status ``name`` (e.g. ``/facecap/tracker: marker tracking``) with ``values`` as
    key/value strings, stamped ``stamp_ns``."""
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                              values=[KeyValue(key=str(k), value=str(v))
                                      for k, v in values.items()])
    return DiagnosticArray(header=header(stamp_ns, ""), status=[status])


def status_values(msg: DiagnosticArray) -> dict[str, dict[str, str]]:
    """{status name: {key: value}} of a DiagnosticArray (tests, tools)."""
    return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}
