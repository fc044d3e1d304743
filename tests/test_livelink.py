"""Live Link Face packets byte for byte against the published field list (Unreal's
FNboSerializeToBuffer layout as the open-source decoders read it), the ARKit -> Unreal order, the
head angle signs and the frame time."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from facecap_animator.arkit import ARKIT_NAMES, INDEX, N_SHAPES, UNREAL_INDEX, UNREAL_ORDER
from facecap_animator.livelink import (FrameTime, LiveLinkEncoder, frame_time, values_61)

DEVICE = "0f4c2a5e-9b1d-4e8f-a6c3-2d7b9e1f0a44"    # 36 characters, as the app's UUIDs
SUBJECT = "facecap"

# The published field list of a version-6 packet, in order: (name, struct format, big-endian).
FIELDS = [("version", ">B"), ("device_id_len", ">i"), ("device_id", "bytes"),
          ("subject_len", ">i"), ("subject", "bytes"), ("frame", ">i"), ("sub_frame", ">f"),
          ("rate_num", ">i"), ("rate_den", ">i"), ("count", ">B"), ("values", ">61f")]


def expected_packet(values, t: FrameTime) -> bytes:
    """The packet written field by field from FIELDS (independent of the encoder)."""
    data = {"version": 6, "device_id_len": len(DEVICE), "device_id": DEVICE.encode(),
            "subject_len": len(SUBJECT), "subject": SUBJECT.encode(), "frame": t.frame,
            "sub_frame": t.sub_frame, "rate_num": t.rate_numerator,
            "rate_den": t.rate_denominator, "count": 61, "values": list(values)}
    out = b""
    for name, fmt in FIELDS:
        if fmt == "bytes":
            out += data[name]
        elif name == "values":
            out += struct.pack(fmt, *data[name])
        else:
            out += struct.pack(fmt, data[name])
    return out


def decode(packet: bytes) -> dict:
    """An independent decoder of the field list (aelzeiny/Animoji livelink.py's reading)."""
    off = 0

    def take(fmt):
        nonlocal off
        v = struct.unpack_from(fmt, packet, off)
        off += struct.calcsize(fmt)
        return v

    version, = take(">B")
    n, = take(">i")
    device = packet[off:off + n].decode()
    off += n
    n, = take(">i")
    subject = packet[off:off + n].decode()
    off += n
    frame, sub, num, den = take(">ifii")
    count, = take(">B")
    values = np.array(take(f">{count}f"))
    assert off == len(packet)
    return dict(version=version, device=device, subject=subject, frame=frame, sub_frame=sub,
                rate=(num, den), values=values)


def test_unreal_order():
    assert len(ARKIT_NAMES) == len(set(ARKIT_NAMES)) == 52
    assert len(UNREAL_ORDER) == 61
    assert UNREAL_ORDER[52:55] == ("HeadYaw", "HeadPitch", "HeadRoll")
    assert UNREAL_ORDER[55:] == ("LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
                                 "RightEyeYaw", "RightEyePitch", "RightEyeRoll")
    # EARFaceBlendShape values of a few shapes (Unreal's enum)
    for name, value in (("eyeBlinkLeft", 0), ("eyeBlinkRight", 7), ("jawOpen", 17),
                        ("mouthFunnel", 19), ("mouthPucker", 20), ("mouthSmileLeft", 23),
                        ("browInnerUp", 43), ("cheekPuff", 46), ("tongueOut", 51)):
        assert UNREAL_INDEX[INDEX[name]] == value
        assert UNREAL_ORDER[value].lower() == name.lower()


def test_packet_bytes_match_field_list():
    rng = np.random.default_rng(1)
    w = rng.uniform(0, 1, N_SHAPES)
    values = values_61(w, [0.1, -0.2, 0.3])
    t = FrameTime(2_592_030, 0.25, 60, 1)
    packet = LiveLinkEncoder(SUBJECT, DEVICE).encode(values, t)
    assert packet == expected_packet(values, t)
    assert len(packet) == len(DEVICE) + len(SUBJECT) + 270
    got = decode(packet)
    assert got["version"] == 6 and got["device"] == DEVICE and got["subject"] == SUBJECT
    assert got["frame"] == 2_592_030 and got["sub_frame"] == 0.25 and got["rate"] == (60, 1)
    assert np.allclose(got["values"][UNREAL_INDEX], w, atol=1e-6)
    # PyLiveLinkFace reads fixed offsets: a little-endian uint32 version over bytes 0..3 and
    # "$" + uuid at 4..40; both hold for a 36-character device id
    assert struct.unpack("<i", packet[0:4])[0] == 6
    assert packet[4:41].decode() == "$" + DEVICE


def test_values_and_head_signs():
    v = values_61(np.eye(N_SHAPES)[INDEX["jawOpen"]], [0.1, 0.2, 0.3])
    assert v[17] == 1.0 and v[:52].sum() == 1.0
    # REP 103 (yaw left, pitch down) -> Unreal (yaw right, pitch up); roll keeps its sign
    assert np.allclose(v[52:55], [-0.1, -0.2, 0.3])
    assert np.all(v[55:] == 0)
    assert np.all(values_61(np.zeros(N_SHAPES), None)[52:] == 0)


def test_frame_time():
    midnight = 1_767_225_600 * 1_000_000_000      # 2026-01-01T00:00:00Z
    noon = midnight + 12 * 3600 * 10**9
    t = frame_time(noon + 500_000_000, 60)         # 12:00:00.5 at 60 fps
    assert (t.frame, t.sub_frame, t.rate_numerator, t.rate_denominator) == \
        (43200 * 60 + 30, 0.0, 60, 1)
    t = frame_time(noon + 10**9 // 240, 60)        # a quarter of a frame
    assert t.frame == 43200 * 60 and t.sub_frame == pytest.approx(0.25, abs=1e-6)
    t = frame_time(midnight + 10**9, 60000, 1001)  # 59.94 fps
    assert t.frame == 59 and t.sub_frame == pytest.approx(60000 / 1001 - 59, abs=1e-6)
    assert frame_time(midnight - 1, 60).frame == 86400 * 60 - 1   # just before midnight
