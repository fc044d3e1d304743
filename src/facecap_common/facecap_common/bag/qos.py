"""QoS profiles <-> the ``offered_qos_profiles`` YAML of rosbag2 (Jazzy, bag metadata version 9).

rosbag2 (``rosbag2_storage/src/rosbag2_storage/qos.cpp``, ``serialize_rclcpp_qos_vector``)
writes one YAML sequence item per publisher, policies as rmw strings, durations as
``{sec, nsec}``::

    - history: keep_last
      depth: 10
      reliability: reliable
      durability: volatile
      deadline:
        sec: 0
        nsec: 0
      lifespan:
        sec: 0
        nsec: 0
      liveliness: system_default
      liveliness_lease_duration:
        sec: 0
        nsec: 0
      avoid_ros_namespace_conventions: false

Reading accepts the integer policies of older bags (metadata version <= 8) too.
"""
from __future__ import annotations

from typing import Iterable

import yaml
from rclpy.duration import Duration, Infinite
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from ..errors import BagError

# rosbag2's default offer and request (Rosbag2QoS = rclcpp::QoS(10)): reliable, volatile, depth 10.
DEFAULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

_INFINITE_NS = Infinite.nanoseconds  # RMW_DURATION_INFINITE, {sec: 9223372036, nsec: 854775807}
# "Infinity" of Foxy-era bags, mapped to RMW_DURATION_INFINITE as rosbag2 does.
_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}


def _time(d: Duration) -> dict:
    ns = int(d.nanoseconds)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy(p) -> str:
    return p.name.lower()  # rclpy enum names are the rmw_qos_*_policy_to_str strings


def _profile_dict(q: QoSProfile) -> dict:
    return {
        "history": _policy(q.history),
        "depth": int(q.depth),
        "reliability": _policy(q.reliability),
        "durability": _policy(q.durability),
        "deadline": _time(q.deadline),
        "lifespan": _time(q.lifespan),
        "liveliness": _policy(q.liveliness),
        "liveliness_lease_duration": _time(q.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
    }


def qos_to_yaml(profiles: QoSProfile | Iterable[QoSProfile]) -> str:
    """rosbag2's ``offered_qos_profiles`` text for one profile or a list (one per publisher)."""
    if isinstance(profiles, QoSProfile):
        profiles = [profiles]
    items = [_profile_dict(q) for q in profiles]
    if not items:
        return ""
    return yaml.safe_dump(items, default_flow_style=False, sort_keys=False).rstrip("\n")


def _parse_policy(enum, value, key: str):
    if isinstance(value, bool):
        raise ValueError(f"{key}: {value!r}")
    if isinstance(value, int):
        return enum(value)
    if isinstance(value, str) and value.upper() in enum.__members__:
        return enum.__members__[value.upper()]
    raise ValueError(f"{key}: unknown value {value!r}")


def _parse_time(value, key: str) -> Duration:
    if not isinstance(value, dict) or "sec" not in value or "nsec" not in value:
        raise ValueError(f"{key}: expected {{sec, nsec}}, got {value!r}")
    sec, nsec = int(value["sec"]), int(value["nsec"])
    ns = sec * 1_000_000_000 + nsec
    if (sec, nsec) in _FOXY_INFINITE or ns >= _INFINITE_NS:
        ns = _INFINITE_NS
    return Duration(nanoseconds=ns)


def qos_from_yaml(text: str) -> list[QoSProfile]:
    """Parse ``offered_qos_profiles``; raises :class:`BagError` on malformed text."""
    if not text or not text.strip():
        return []
    try:
        items = yaml.safe_load(text)
        if not isinstance(items, list):
            raise ValueError("expected a YAML list of profiles")
        out = []
        for item in items:
            if not isinstance(item, dict):
                raise ValueError(f"expected a mapping, got {item!r}")
            history = _parse_policy(HistoryPolicy, item["history"], "history")
            if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
                history = HistoryPolicy.KEEP_LAST
            depth = int(item.get("depth", 0)) or DEFAULT_QOS.depth
            out.append(QoSProfile(
                history=history, depth=depth,
                reliability=_parse_policy(ReliabilityPolicy, item["reliability"], "reliability"),
                durability=_parse_policy(DurabilityPolicy, item["durability"], "durability"),
                deadline=_parse_time(item["deadline"], "deadline"),
                lifespan=_parse_time(item["lifespan"], "lifespan"),
                liveliness=_parse_policy(LivelinessPolicy, item["liveliness"], "liveliness"),
                liveliness_lease_duration=_parse_time(item["liveliness_lease_duration"],
                                                      "liveliness_lease_duration"),
                avoid_ros_namespace_conventions=bool(item["avoid_ros_namespace_conventions"])))
        return out
    except (yaml.YAMLError, KeyError, ValueError, TypeError) as e:
        what = f"missing key {e}" if isinstance(e, KeyError) else str(e).splitlines()[0]
        raise BagError(f"offered_qos_profiles is malformed: {what}") from None


def playback_qos(profiles: list[QoSProfile]) -> QoSProfile:
    """The profile to offer when replaying a topic recorded with ``profiles``.

    As rosbag2 (``adapt_offer_to_recorded_offers``): if every recorded publisher offered the same
    compatibility-relevant policies (reliability, durability, deadline, liveliness and its lease),
    offer that profile; otherwise, or with nothing recorded, offer :data:`DEFAULT_QOS`. Unlike
    rosbag2, the recorded history depth is kept (a latched camera_info stays depth 1).
    """
    if not profiles:
        return DEFAULT_QOS

    def key(q):
        return (q.reliability, q.durability, q.deadline.nanoseconds, q.liveliness,
                q.liveliness_lease_duration.nanoseconds)

    if not all(key(q) == key(profiles[0]) for q in profiles):
        return DEFAULT_QOS
    q = profiles[0]
    if q.reliability == ReliabilityPolicy.UNKNOWN:
        q.reliability = DEFAULT_QOS.reliability
    if q.durability == DurabilityPolicy.UNKNOWN:
        q.durability = DEFAULT_QOS.durability
    if q.liveliness == LivelinessPolicy.UNKNOWN:
        q.liveliness = LivelinessPolicy.SYSTEM_DEFAULT
    return q


def request_qos(offered: list[QoSProfile], *, min_depth: int = 10) -> QoSProfile:
    """The profile to subscribe with so that every offering publisher connects (rosbag2's
    ``adapt_request_to_offers``): reliable only if all offer reliable, transient local only if all
    offer it; keep last, deep enough for the deepest publisher queue."""
    if not offered:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=min_depth,
                          reliability=DEFAULT_QOS.reliability, durability=DEFAULT_QOS.durability)
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    depth = max([min_depth] + [int(q.depth) for q in offered])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
