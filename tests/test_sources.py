"""Frame sources (pure core): video files, image folders, bags, start frame, loop, pacing, errors.

Videos are real FFV1 .mkv files written with cv2.VideoWriter; each frame carries its index as a
row of black/white blocks so order and seeking are checked on the decoded pixels.
"""
from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from facecap_common import bag
from facecap_common.errors import SourceError
from facecap_common.session import parse_rate as session_parse_rate
from facecap_tracker.sources import (DeviceSource, Frame, ImageFolderSource, Pacer,
                                     VideoFileSource, open_source, parse_rate)

W, H, BITS, BLOCK = 160, 120, 8, 16


def pattern(i: int, w: int = W, h: int = H) -> np.ndarray:
    """A BGR frame whose top row of 16x16 blocks spells ``i`` in binary (LSB first)."""
    img = np.full((h, w, 3), 60, np.uint8)
    img[BLOCK * 2:, :, 1] = (i * 37) % 256                   # some content below the code
    bits = (i >> np.arange(BITS)) & 1
    row = np.repeat(bits * 255, BLOCK).astype(np.uint8)      # (BITS*BLOCK,)
    img[:BLOCK, :BITS * BLOCK] = row[None, :, None]
    return img


def decode_index(img: np.ndarray) -> int:
    blocks = img[:BLOCK, :BITS * BLOCK].reshape(BLOCK, BITS, BLOCK, 3).mean(axis=(0, 2, 3))
    return int(((blocks > 127) << np.arange(BITS)).sum())


def write_video(path, n: int, fps: float = 30.0) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (W, H))
    assert w.isOpened()
    for i in range(n):
        w.write(pattern(i))
    w.release()


def write_folder(folder, n: int, ext: str = ".png") -> None:
    folder.mkdir(exist_ok=True)
    for i in range(n):
        assert cv2.imwrite(str(folder / f"frame{i}{ext}"), pattern(i))


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.mkv"
    write_video(path, 30, fps=25.0)
    return path


# ------------------------------------------------------------------------------- video files
def test_video_file_frames_in_order(video):
    with open_source(str(video)) as src:
        assert isinstance(src, VideoFileSource)
        assert src.frame_count == 30 and src.fps == pytest.approx(25.0)
        frames = list(src)
    assert [f.index for f in frames] == list(range(30))
    assert [decode_index(f.image) for f in frames] == list(range(30))
    assert frames[0].image.shape == (H, W, 3) and frames[0].image.dtype == np.uint8
    assert all(f.stamp_ns is None for f in frames)


def test_video_start_frame_seeks(video):
    with open_source(video, start_frame=17) as src:
        frames = list(src)
    assert [f.index for f in frames] == list(range(17, 30))
    assert [decode_index(f.image) for f in frames] == list(range(17, 30))


def test_video_loop_restarts_at_start_frame(video):
    with open_source(video, start_frame=27, loop=True) as src:
        frames = [f for _, f in zip(range(8), src)]
    assert [decode_index(f.image) for f in frames] == [27, 28, 29, 27, 28, 29, 27, 28]
    assert [f.index for f in frames] == [27, 28, 29, 27, 28, 29, 27, 28]
    assert [f.loop for f in frames] == [0, 0, 0, 1, 1, 1, 2, 2]


def test_start_frame_past_end(video):
    with pytest.raises(SourceError, match=r"clip\.mkv: start_frame 40 is past the end"):
        open_source(video, start_frame=40)


def test_missing_file(tmp_path):
    with pytest.raises(SourceError, match=r"nothere\.mp4: no such file"):
        open_source(str(tmp_path / "nothere.mp4"))


def test_random_bytes_are_not_a_video(tmp_path):
    bad = tmp_path / "noise.mp4"
    bad.write_bytes(np.random.default_rng(1).integers(0, 256, 50_000, np.uint8).tobytes())
    with pytest.raises(SourceError) as e:
        open_source(bad)
    assert str(e.value).startswith(str(bad)) and "not a decodable video" in str(e.value)


def test_empty_file(tmp_path):
    (tmp_path / "empty.mkv").write_bytes(b"")
    with pytest.raises(SourceError, match="empty.mkv: file is empty"):
        open_source(tmp_path / "empty.mkv")


def test_truncated_video_is_reported_not_silently_short(tmp_path, video):
    cut = tmp_path / "cut.mkv"
    data = video.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError) as e:
        with open_source(cut) as src:
            n = sum(1 for _ in src)
            pytest.fail(f"read {n} frames of a truncated video without an error")
    assert str(e.value).startswith(str(cut)) and "truncated" in str(e.value)


def test_truncated_mp4_header_only(tmp_path):
    """An .mp4 whose index (moov atom, written last) was cut off cannot be opened at all."""
    mp4 = tmp_path / "clip.mp4"
    w = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    if not w.isOpened():
        pytest.skip("no mp4v encoder in this OpenCV build")
    for i in range(20):
        w.write(pattern(i))
    w.release()
    data = mp4.read_bytes()
    mp4.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(SourceError, match=r"clip\.mp4: not a decodable video"):
        open_source(mp4)


def test_opencv_and_ffmpeg_print_nothing(tmp_path):
    """Bad input gives our one line only: FFmpeg/OpenCV warnings are silenced (a subprocess, so
    the check sees the real stderr)."""
    import subprocess
    import sys
    bad = tmp_path / "noise.mp4"
    bad.write_bytes(os.urandom(20_000))
    code = ("import sys\nfrom facecap_tracker.sources import open_source, SourceError\n"
            "for u in sys.argv[1:]:\n"
            "    try: open_source(u)\n"
            "    except SourceError as e: print(e)\n")
    r = subprocess.run([sys.executable, "-c", code, str(bad), "/dev/video99"],
                       capture_output=True, text=True, timeout=60)
    assert r.stderr == ""
    assert r.stdout.splitlines() == [f"{bad}: not a decodable video (unknown format, corrupt or "
                                     f"truncated)", "/dev/video99: no such video device"]


# ----------------------------------------------------------------------------- image folders
def test_image_folder_natural_order_and_formats(tmp_path):
    folder = tmp_path / "frames"
    write_folder(folder, 12)                              # frame0 .. frame11: natural order
    (folder / "notes.txt").write_text("not an image")
    with open_source(str(folder), fps=12.0) as src:
        assert isinstance(src, ImageFolderSource)
        assert src.frame_count == 12 and src.fps == 12.0
        assert [decode_index(f.image) for f in src] == list(range(12))


def test_image_folder_start_and_loop(tmp_path):
    folder = tmp_path / "frames"
    write_folder(folder, 4, ext=".bmp")
    with open_source(folder, start_frame=2, loop=True) as src:
        got = [decode_index(f.image) for _, f in zip(range(6), src)]
    assert got == [2, 3, 2, 3, 2, 3]


def test_folder_without_images(tmp_path):
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(SourceError, match="no images"):
        open_source(tmp_path)


def test_corrupt_image_in_folder_names_the_file(tmp_path):
    folder = tmp_path / "frames"
    write_folder(folder, 5, ext=".jpg")
    (folder / "frame2.jpg").write_bytes(b"\xff\xd8\xff garbage")
    with open_source(folder) as src:
        assert decode_index(src.read().image) == 0
        assert decode_index(src.read().image) == 1
        with pytest.raises(SourceError, match=r"frame2\.jpg: cannot decode image"):
            src.read()


def test_image_of_another_size_in_folder(tmp_path):
    folder = tmp_path / "frames"
    write_folder(folder, 2)
    cv2.imwrite(str(folder / "frame2.png"), pattern(2, w=200, h=150))
    with pytest.raises(SourceError, match=r"frame2\.png: image is 200x150, earlier frames are "
                                          r"160x120"):
        list(open_source(folder))


# ----------------------------------------------------------------------------------- devices
def test_missing_device_path():
    with pytest.raises(SourceError) as e:
        open_source("/dev/video99")
    assert str(e.value) == "/dev/video99: no such video device"


@pytest.mark.parametrize("uri", [99, "99"])
def test_missing_device_index(uri):
    with pytest.raises(SourceError) as e:
        open_source(uri)
    assert str(e.value) == "/dev/video99 (index 99): no such video device"


@pytest.mark.parametrize("uri, index", [("0", 0), ("3", 3), (3, 3)])
def test_digit_string_is_a_device_index(monkeypatch, uri, index):
    """"0" / "3" (e.g. a session's ``source.uri: '0'``) name /dev/videoN, never a relative path."""
    opened = []
    monkeypatch.setattr(DeviceSource, "_open", lambda self: opened.append(self.path))
    src = open_source(uri)
    assert isinstance(src, DeviceSource) and src.index == index
    assert opened == [f"/dev/video{index}"]


def test_device_path_that_is_not_a_device():
    with pytest.raises(SourceError, match="/dev/null: cannot open the video device|"
                                          "/dev/null: permission denied"):
        DeviceSource("/dev/null").open()
    with pytest.raises(SourceError, match="not a video device"):
        DeviceSource("/dev/shm").open()


def test_device_refuses_start_frame_and_bad_fourcc():
    with pytest.raises(SourceError, match="start_frame does not apply to a live device"):
        DeviceSource("/dev/video0", start_frame=3)
    with pytest.raises(SourceError, match="fourcc must be 4 characters"):
        DeviceSource(0, fourcc="MJPEG")


def test_nothing_to_open():
    with pytest.raises(SourceError, match="no frame source given"):
        open_source("")


# ----------------------------------------------------------------------------------- bags
def test_bag_source_raw_and_compressed(tmp_path):
    from facecap_common.wire.header import header
    from facecap_common.wire.image import compressed_to_msg, image_to_msg

    stamps = [1_000_000_000 + k * 40_000_000 for k in range(6)]
    raw, comp = tmp_path / "raw.mcap", tmp_path / "comp.mcap"
    with bag.BagWriter(raw) as w_raw, bag.BagWriter(comp) as w_comp:
        for i, t in enumerate(stamps):
            w_raw.write("/facecap/image_raw", image_to_msg(pattern(i), header(t, "cam")), t + 5)
            w_raw.write("/facecap/markers_2d_dummy_not_an_image",
                        image_to_msg(pattern(99), header(t, "cam")), t + 6)
            w_comp.write("/facecap/image_raw/compressed",
                         compressed_to_msg(pattern(i), header(t, "cam"), quality=95), t + 5)
    for path, topic in ((raw, "/facecap/image_raw"), (comp, "/facecap/image_raw/compressed")):
        with open_source(str(path), start_frame=1) as src:
            frames = list(src)
            assert src.topic == topic
        assert [decode_index(f.image) for f in frames] == [1, 2, 3, 4, 5]
        assert [f.stamp_ns for f in frames] == stamps[1:]
    with open_source(raw, loop=True) as src:
        assert [decode_index(f.image) for _, f in zip(range(8), src)] == [0, 1, 2, 3, 4, 5, 0, 1]


def test_bag_errors(tmp_path):
    from std_msgs.msg import String
    other = tmp_path / "other.mcap"
    with bag.BagWriter(other) as w:
        w.write("/chatter", String(data="hi"), 1)
    with pytest.raises(SourceError, match=r"other\.mcap: no image topic .*the bag has /chatter"):
        open_source(other)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(1000))
    with pytest.raises(SourceError, match=r"junk\.mcap.*not an MCAP file"):
        open_source(junk)


# ------------------------------------------------------------------------------------ pacing
class FakeClock:
    """Monotonic ns clock that only moves when the pacer sleeps or the test says so."""

    def __init__(self):
        self.t = 5_000_000_000
        self.sleeps: list[float] = []

    def clock(self) -> int:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += int(round(seconds * 1e9))


def frames(n, stamps=None):
    return [Frame(np.zeros((1, 1, 3), np.uint8), i, None if stamps is None else stamps[i])
            for i in range(n)]


def release_times(pacer, clock, fs, work_ns=0, extra=None):
    out = []
    for i, f in enumerate(fs):
        pacer.wait(f)
        out.append(clock.t)
        clock.t += work_ns + (extra or {}).get(i, 0)
    return out


def test_pacer_fixed_rate_absolute_deadlines_do_not_drift():
    c = FakeClock()
    p = Pacer(10.0, clock=c.clock, sleep=c.sleep)
    t = release_times(p, c, frames(20), work_ns=37_000_000)   # 37 ms of work per 100 ms frame
    assert np.all(np.diff(t) == 100_000_000)
    assert t[-1] - t[0] == 19 * 100_000_000 and p.late == 0


def test_pacer_late_frame_reanchors_instead_of_bursting():
    c = FakeClock()
    p = Pacer(10.0, clock=c.clock, sleep=c.sleep)
    t = release_times(p, c, frames(6), extra={2: 350_000_000})   # frame 2's work overruns
    d = np.diff(t)
    assert d[0] == d[1] == 100_000_000
    assert d[2] == 350_000_000              # frame 3 released as soon as possible ...
    assert d[3] == d[4] == 100_000_000      # ... then the schedule continues from there
    assert p.late == 1


def test_pacer_slightly_late_frame_keeps_schedule():
    c = FakeClock()
    p = Pacer(10.0, clock=c.clock, sleep=c.sleep)
    t = release_times(p, c, frames(5), extra={1: 130_000_000})   # 30 ms late, within slack
    assert t[3] - t[0] == 300_000_000 and p.late == 0


def test_pacer_realtime_follows_recorded_stamps_and_reanchors_on_loop():
    c = FakeClock()
    stamps = [0, 10_000_000, 50_000_000, 60_000_000, 0, 20_000_000]   # bag looped at frame 4
    p = Pacer("realtime", clock=c.clock, sleep=c.sleep)
    t = release_times(p, c, frames(6, [s + 7_000_000_000 for s in stamps]))
    assert list(np.diff(t)) == [10_000_000, 40_000_000, 10_000_000, 0, 20_000_000]


def test_pacer_realtime_uses_source_fps_without_stamps():
    c = FakeClock()
    p = Pacer("realtime", fps=25.0, clock=c.clock, sleep=c.sleep)
    t = release_times(p, c, frames(4))
    assert list(np.diff(t)) == [40_000_000] * 3


@pytest.mark.parametrize("kw", [{"rate": "max"}, {"rate": "realtime", "live": True}])
def test_pacer_never_waits_for_max_or_live_device(kw):
    c = FakeClock()
    p = Pacer(kw.pop("rate"), clock=c.clock, sleep=c.sleep, **kw)
    release_times(p, c, frames(10, list(range(10))))
    assert c.sleeps == [] and p.released == 10


class StoppingClock(FakeClock):
    """A clock whose sleep reports a stop (returns True, as threading.Event.wait does once set)
    without the time moving; fails the test instead of hanging if the pacer keeps sleeping."""

    def sleep(self, seconds: float) -> bool:
        self.sleeps.append(seconds)
        if len(self.sleeps) > 10:
            raise AssertionError(f"Pacer.wait busy-spins after a stop ({len(self.sleeps)} sleeps)")
        return True


@pytest.mark.parametrize("rate", [10.0, "realtime"])
def test_pacer_returns_at_once_when_the_sleep_reports_a_stop(rate):
    c = StoppingClock()
    p = Pacer(rate, fps=25.0, clock=c.clock, sleep=c.sleep)
    f0, f1 = frames(2)
    assert p.wait(f0) == 0 and not p.stopped        # the first frame is due at once
    assert p.wait(f1) == 0
    assert p.stopped and len(c.sleeps) == 1 and p.released == 1


@pytest.mark.parametrize("bad", ["fast", "0", -5, 0.0, True, "nan"])
def test_bad_rate(bad):
    with pytest.raises(SourceError, match="rate"):
        parse_rate(bad)


@pytest.mark.parametrize("value", ["RealTime", "max", "59.94", 30, "fast", True, -1])
def test_parse_rate_is_the_session_one(value):
    """sources.parse_rate is facecap_common.session.parse_rate, raising SourceError."""
    try:
        want = session_parse_rate(value, where="rate")
    except Exception as e:  # noqa: BLE001
        with pytest.raises(SourceError) as got:
            parse_rate(value)
        assert str(got.value) == str(e)
    else:
        assert parse_rate(value) == want


def test_rate_words_and_numbers():
    assert parse_rate("RealTime") == "realtime" and parse_rate("max") == "max"
    assert parse_rate("59.94") == 59.94 and parse_rate(30) == 30.0
