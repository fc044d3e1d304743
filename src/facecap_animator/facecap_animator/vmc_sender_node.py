"""``vmc_sender``: streams blendshapes and the head pose to a VMC receiver (OSC over UDP).

Subscribes ``blendshapes`` and ``head_pose``; per blendshapes message sends the frame's OSC
bundles (:mod:`facecap_animator.vmc`: ``/VMC/Ext/OK``, ``/VMC/Ext/T``, ``/VMC/Ext/Bone/Pos``
"Head", ``/VMC/Ext/Blend/Val`` per shape, ``/VMC/Ext/Blend/Apply``) to ``host:port``. Naming:
``vrm0`` (the VRM 0 presets A, I, U, E, O, Blink, Blink_L, Blink_R, Joy, Angry, Sorrow, Fun) or
``perfect_sync`` (the 52 ARKit names). ``/VMC/Ext/T`` is the frame's stamp in seconds since the
first frame; the head position is its translation from the first head pose received.

    vmc_sender --ros-args -p host:=192.168.1.20 -p port:=39539 -p naming:=perfect_sync
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from facecap_common.node import param, run_node

from .sender_node import HeadState, SenderNode, diagnostics_param, port_param
from .vmc import VMC_PORT, Naming, VmcEncoder, head_to_unity

NODE_NAME = "vmc_sender"


@dataclass(frozen=True)
class VmcSenderParams:
    host: str = param("127.0.0.1", "Host name or address of the VMC receiver.")
    port: int = port_param(VMC_PORT, "UDP port of the VMC receiver.")
    local_port: int = port_param(0, "Local UDP port to send from (0: any free port).",
                                 allow_zero=True)
    naming: str = param(Naming.PERFECT_SYNC.value,
                        "Blend shape names: perfect_sync (the 52 ARKit names) or vrm0 "
                        "(the 12 VRM 0 presets, mapped from the ARKit weights).",
                        choices=[n.value for n in Naming])
    send_head: bool = param(True, "Send the head as /VMC/Ext/Bone/Pos \"Head\".")
    diagnostics_period: float = diagnostics_param()


class VmcSenderNode(SenderNode):
    def __init__(self):
        super().__init__(NODE_NAME, VmcSenderParams())

    def configure(self, p: VmcSenderParams) -> None:
        self.encoder = VmcEncoder(Naming(p.naming))     # declare_parameters checked the choice
        self._stamp0: int | None = None

    def datagrams(self, arkit: np.ndarray, stamp: int, head: HeadState | None) -> list[bytes]:
        if self._stamp0 is None or stamp < self._stamp0:
            self._stamp0 = stamp
        unity = None
        if head is not None and self.params.send_head:
            unity = head_to_unity(head.R, head.t - head.t0)
        return self.encoder.encode(arkit, (stamp - self._stamp0) * 1e-9, unity,
                                   tracking=head is not None)


def main(args=None):
    sys.exit(run_node(VmcSenderNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
