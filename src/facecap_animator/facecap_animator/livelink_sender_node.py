"""``livelink_sender``: streams blendshapes and the head pose as Live Link Face packets (UDP).

Subscribes ``blendshapes`` and ``head_pose``; per blendshapes message sends one packet
(:mod:`facecap_animator.livelink`: version 6, device id, subject name, frame time, 61 values) to
``host:port`` (Unreal's Live Link Face source listens on 11111). The frame time is the message
stamp as frames since UTC midnight at ``frame_rate``; the head yaw/pitch/roll come from the
head pose (0 while none is received).

    livelink_sender --ros-args -p host:=192.168.1.30 -p subject_name:=facecap
"""
from __future__ import annotations

import socket
import sys
import uuid
from dataclasses import dataclass

import numpy as np

from facecap_common.errors import FacecapError
from facecap_common.node import param, run_node

from .head_angles import head_ypr
from .livelink import LIVELINK_PORT, LiveLinkEncoder, frame_time, values_61
from .sender_node import HeadState, SenderNode, diagnostics_param, port_param

NODE_NAME = "livelink_sender"
# Namespace of the default device id: a UUID derived from the host name, stable across runs
# (the app sends its own device's identifier; Unreal lists subjects per device).
DEVICE_ID_NAMESPACE = uuid.UUID("6f1c0d3e-2b7a-4c52-9d0e-facec0000000")
MAX_NAME_BYTES = 255     # keep the strings short: they are repeated in every packet


@dataclass(frozen=True)
class LiveLinkSenderParams:
    host: str = param("127.0.0.1", "Host name or address of the Unreal Engine machine.")
    port: int = port_param(LIVELINK_PORT, "UDP port of Unreal's Live Link Face source.")
    local_port: int = port_param(0, "Local UDP port to send from (0: any free port).",
                                 allow_zero=True)
    subject_name: str = param("facecap", "Live Link subject name shown in Unreal.")
    device_id: str = param("", "Device id sent in every packet (empty: a UUID derived from "
                               "this host's name).")
    frame_rate: int = param(60, "Frame rate numerator of the frame time (frames per second "
                                "when frame_rate_denominator is 1).", minimum=1)
    frame_rate_denominator: int = param(1, "Frame rate denominator (e.g. 1001 for 59.94 "
                                           "with frame_rate 60000).", minimum=1)
    diagnostics_period: float = diagnostics_param()


class LiveLinkSenderNode(SenderNode):
    def __init__(self):
        super().__init__(NODE_NAME, LiveLinkSenderParams())

    def configure(self, p: LiveLinkSenderParams) -> None:
        device = p.device_id or str(uuid.uuid5(DEVICE_ID_NAMESPACE, socket.gethostname()))
        for name, value in (("subject_name", p.subject_name), ("device_id", device)):
            if not value.strip() or len(value.encode("utf-8")) > MAX_NAME_BYTES:
                raise FacecapError(f"parameter '{name}': must be 1..{MAX_NAME_BYTES} bytes, "
                                   f"got {value!r}")
        self.encoder = LiveLinkEncoder(p.subject_name, device)

    def datagrams(self, arkit: np.ndarray, stamp: int, head: HeadState | None) -> list[bytes]:
        p = self.params
        ypr = head_ypr(head.R) if head is not None else None
        return [self.encoder.encode(values_61(arkit, ypr),
                                    frame_time(stamp, p.frame_rate, p.frame_rate_denominator))]


def main(args=None):
    sys.exit(run_node(LiveLinkSenderNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
