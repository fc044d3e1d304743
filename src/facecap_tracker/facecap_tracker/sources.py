"""Frame sources: a V4L2 camera, a video file, an image folder or an MCAP bag, behind one interface.

Pure core (no rclpy at import): the ``frame_source`` node and offline processing both use it.

>>> with open_source("capture.mkv", start_frame=10) as src:      # doctest: +SKIP
...     for frame in src:                                          # Frame(image, index, stamp_ns)
...         ...

Every source yields :class:`Frame` objects: ``image`` is an HxWx3 uint8 BGR array, ``index`` the
frame's position in the source (restarting at ``start_frame`` when the source loops) and
``stamp_ns`` the capture time when the source knows it (a device: wall-clock time when ``grab()``
returned; a bag: the recorded header stamp), else ``None``.

Anything that stops a source from opening or reading raises :class:`SourceError` with one line
naming the device or file and the problem.

:class:`Pacer` releases frames at the requested rate on absolute deadlines (no drift).
"""
from __future__ import annotations

import os
import re
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

# OpenCV and FFmpeg print their own warnings ("moov atom not found", "can't be used to capture by
# name") on stderr; facecap reports those conditions itself as one SourceError line. Read lazily
# by OpenCV when the FFmpeg backend first opens a file.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from facecap_common.errors import FacecapError, SessionError, SourceError  # noqa: E402
from facecap_common.session import parse_rate as _parse_rate  # noqa: E402

cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
BAG_IMAGE_TOPICS = ("/facecap/image_raw", "/facecap/image_raw/compressed")
BAG_CAMERA_INFO_TOPIC = "/facecap/camera_info"
DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class Frame:
    """One image from a source."""

    image: np.ndarray          #: (H, W, 3) uint8, BGR
    index: int                 #: position in the source (0-based; restarts when looping)
    stamp_ns: int | None       #: capture time (device: wall clock at grab; bag: recorded stamp)
    loop: int = 0              #: how many times the source has wrapped around before this frame


class FrameSource:
    """Base of all sources: ``open()``, ``read()`` / iteration, ``close()``, context manager.

    Subclasses implement ``_open``, ``_read`` (next frame or ``None`` at the end), ``_seek`` (to a
    frame index; only seekable sources) and ``_close``. ``loop`` and ``start_frame`` are handled
    here.
    """

    live = False            #: a live device: frames arrive at the device's pace, stamps are real
    seekable = True

    def __init__(self, uri, *, start_frame: int = 0, loop: bool = False):
        if isinstance(start_frame, bool) or not isinstance(start_frame, int) or start_frame < 0:
            raise SourceError(f"{uri}: start_frame must be a non-negative integer, "
                              f"got {start_frame!r}")
        self.uri = uri
        self.start_frame = start_frame
        self.loop = bool(loop)
        self.fps: float | None = None          #: nominal frame rate, if known
        self.frame_count: int | None = None    #: frames in the source, if known
        self.notes: list[str] = []             #: non-fatal remarks for the user (log them)
        self.camera = None                     #: CameraIntrinsics recorded with the frames (bags)
        self._opened = False
        self._loops = 0

    @property
    def name(self) -> str:
        return str(self.uri)

    # -- public interface ----------------------------------------------------------------------
    def open(self) -> "FrameSource":
        if not self._opened:
            self._open()
            self._opened = True
            if self.start_frame:
                self._seek(self.start_frame)
        return self

    def read(self) -> Frame | None:
        """The next frame, or ``None`` at the end of a (non-looping) source."""
        if not self._opened:
            self.open()
        frame = self._read()
        if frame is None and self.loop and self.seekable:
            self._seek(self.start_frame)
            self._loops += 1
            frame = self._read()
        if frame is not None and self._loops:
            frame = Frame(frame.image, frame.index, frame.stamp_ns, self._loops)
        return frame

    def close(self) -> None:
        if self._opened:
            self._opened = False
            self._close()

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> "FrameSource":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- subclass hooks ------------------------------------------------------------------------
    def _open(self) -> None:
        raise NotImplementedError

    def _read(self) -> Frame | None:
        raise NotImplementedError

    def _seek(self, index: int) -> None:
        raise SourceError(f"{self.name}: cannot seek")

    def _close(self) -> None:
        pass


# ---------------------------------------------------------------------------------- devices
def _fourcc_str(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))


class DeviceSource(FrameSource):
    """A V4L2 camera (``/dev/videoN`` or the index N); settings applied via ``cv2.CAP_V4L2``.

    Width, height and FOURCC must be accepted exactly (else :class:`SourceError`, naming what the
    device chose); a frame rate the device rounds is accepted with a note in :attr:`notes`.
    ``stamp_ns`` is ``time.time_ns()`` taken as soon as ``grab()`` returns. A live device never
    ends, so ``loop`` does not apply; ``start_frame`` must be 0.
    """

    live = True
    seekable = False

    def __init__(self, device, *, width: int = 0, height: int = 0, fps: float = 0.0,
                 fourcc: str = "", start_frame: int = 0, loop: bool = False):
        super().__init__(device, start_frame=0, loop=False)
        if isinstance(device, int) or (isinstance(device, str) and device.isdigit()):
            self.index: int | None = int(device)
            self.path = f"/dev/video{int(device)}"
        else:
            self.index = None
            self.path = str(device)
        if start_frame:
            raise SourceError(f"{self.path}: start_frame does not apply to a live device")
        if fourcc and len(fourcc) != 4:
            raise SourceError(f"{self.path}: fourcc must be 4 characters (e.g. MJPG, YUYV), "
                              f"got {fourcc!r}")
        self.requested = {"width": int(width or 0), "height": int(height or 0),
                          "fps": float(fps or 0.0), "fourcc": fourcc or ""}
        self.fps = self.requested["fps"] or None
        self._cap = None

    @property
    def name(self) -> str:
        return self.path if self.index is None else f"{self.path} (index {self.index})"

    def _open(self) -> None:
        path = self.path
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise SourceError(f"{self.name}: no such video device") from None
        except OSError as e:
            raise SourceError(f"{self.name}: cannot access ({e.strerror})") from None
        if not stat.S_ISCHR(st.st_mode):
            raise SourceError(f"{self.name}: not a video device (not a character device)")
        if not os.access(path, os.R_OK | os.W_OK):
            raise SourceError(f"{self.name}: permission denied (add the user to the 'video' "
                              f"group)")
        cap = cv2.VideoCapture(path, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise SourceError(f"{self.name}: cannot open the video device (busy, or not a "
                              f"capture device)")
        self._cap = cap
        req = self.requested
        if req["fourcc"]:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*req["fourcc"]))
        if req["width"]:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, req["width"])
        if req["height"]:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, req["height"])
        if req["fps"]:
            cap.set(cv2.CAP_PROP_FPS, req["fps"])
        got = {"width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
               "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
               "fps": float(cap.get(cv2.CAP_PROP_FPS)),
               "fourcc": _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC))}
        self.accepted = got
        wrong = [f"{k} {req[k]} (device chose {got[k]})" for k in ("width", "height", "fourcc")
                 if req[k] and req[k] != got[k]]
        if wrong:
            self._close()
            raise SourceError(f"{self.name}: device does not accept {', '.join(wrong)}")
        if req["fps"] and abs(got["fps"] - req["fps"]) > 0.01 * req["fps"]:
            self.notes.append(f"{self.name}: asked for {req['fps']:g} fps, device runs at "
                              f"{got['fps']:g} fps")
        self.fps = got["fps"] or self.fps
        self._next = 0

    def _read(self) -> Frame | None:
        if not self._cap.grab():
            raise SourceError(f"{self.name}: the device stopped delivering frames")
        stamp = time.time_ns()
        ok, image = self._cap.retrieve()
        if not ok or image is None:
            raise SourceError(f"{self.name}: cannot decode frame {self._next} from the device")
        frame = Frame(_bgr(image), self._next, stamp)
        self._next += 1
        return frame

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


# ------------------------------------------------------------------------------ video files
class VideoFileSource(FrameSource):
    """Any video file FFmpeg decodes; ``start_frame`` by seeking; ``frame_count`` from the header.

    A file that opens but ends before the frame count its header announces is reported as
    truncated (:class:`SourceError`) rather than silently ending early.
    """

    def __init__(self, path, *, start_frame: int = 0, loop: bool = False, fps: float = 0.0):
        super().__init__(Path(path), start_frame=start_frame, loop=loop)
        self.path = Path(path)
        self._fps_override = float(fps or 0.0)
        self._cap = None

    def _open(self) -> None:
        _check_file(self.path)
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            raise SourceError(f"{self.path}: not a decodable video (unknown format, corrupt or "
                              f"truncated)")
        self._cap = cap
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_count = count if count > 0 else None
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.fps = self._fps_override or (fps if 0 < fps < 1000 else DEFAULT_FPS)
        self._next = 0
        # Decode the first frame now: a file that opens but holds no decodable frame is refused
        # at open time, not after the node has started.
        self._pending = self._decode()
        if self._pending is None:
            self._close()
            raise SourceError(f"{self.path}: no decodable frames (corrupt or truncated)")

    def _decode(self) -> Frame | None:
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        frame = Frame(_bgr(image), self._next, None)
        self._next += 1
        return frame

    def _read(self) -> Frame | None:
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        frame = self._decode()
        # Tolerate a header count one off (estimated from the duration by some muxers).
        if frame is None and self.frame_count is not None and self._next < self.frame_count - 1:
            raise SourceError(f"{self.path}: truncated or corrupt: decoding stopped at frame "
                              f"{self._next} of {self.frame_count}")
        return frame

    def _seek(self, index: int) -> None:
        if self.frame_count is not None and index >= self.frame_count:
            raise SourceError(f"{self.path}: start_frame {index} is past the end "
                              f"({self.frame_count} frames)")
        if index == 0 and self._next == 1 and self._pending is not None:
            return  # already there (the frame decoded at open)
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        self._next = index
        self._pending = self._decode()
        if self._pending is None:
            raise SourceError(f"{self.path}: cannot seek to frame {index}")

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _check_file(path: Path) -> None:
    if not path.exists():
        raise SourceError(f"{path}: no such file")
    if not path.is_file():
        raise SourceError(f"{path}: not a regular file")
    if not os.access(path, os.R_OK):
        raise SourceError(f"{path}: permission denied")
    if path.stat().st_size == 0:
        raise SourceError(f"{path}: file is empty")


# ----------------------------------------------------------------------------- image folders
def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


class ImageFolderSource(FrameSource):
    """The png/jpg/bmp/tif images of a folder in natural order (``f2.png`` before ``f10.png``).

    ``fps`` is the nominal rate used by ``rate=realtime`` (default 30). Every image must decode and
    have the size of the first one.
    """

    def __init__(self, folder, *, start_frame: int = 0, loop: bool = False, fps: float = 0.0):
        super().__init__(Path(folder), start_frame=start_frame, loop=loop)
        self.folder = Path(folder)
        self.fps = float(fps or DEFAULT_FPS)
        self.files: list[Path] = []
        self._shape = None

    def _open(self) -> None:
        if not self.folder.is_dir():
            raise SourceError(f"{self.folder}: no such folder")
        self.files = sorted((p for p in self.folder.iterdir()
                             if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()),
                            key=_natural_key)
        if not self.files:
            raise SourceError(f"{self.folder}: no images ({', '.join(IMAGE_EXTENSIONS)}) in "
                              f"the folder")
        self.frame_count = len(self.files)
        self._next = 0

    def _read(self) -> Frame | None:
        if self._next >= len(self.files):
            return None
        path = self.files[self._next]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"{path}: cannot decode image (corrupt or not an image)")
        if self._shape is None:
            self._shape = image.shape
        elif image.shape != self._shape:
            raise SourceError(f"{path}: image is {image.shape[1]}x{image.shape[0]}, earlier "
                              f"frames are {self._shape[1]}x{self._shape[0]}")
        frame = Frame(image, self._next, None)
        self._next += 1
        return frame

    def _seek(self, index: int) -> None:
        if index >= len(self.files):
            raise SourceError(f"{self.folder}: start_frame {index} is past the end "
                              f"({len(self.files)} images)")
        self._next = index


# --------------------------------------------------------------------------------------- bags
class BagSource(FrameSource):
    """The camera images of an ``.mcap`` bag, with their recorded header stamps for pacing.

    Reads ``/facecap/image_raw`` (sensor_msgs/Image) or, when the bag has no raw images,
    ``/facecap/image_raw/compressed`` (sensor_msgs/CompressedImage); ``topic`` chooses another.
    The first recorded ``/facecap/camera_info`` becomes :attr:`camera`.
    Needs the ROS message types (``facecap_common.bag``), imported only when a bag is opened.
    """

    def __init__(self, path, *, start_frame: int = 0, loop: bool = False, topic: str = "",
                 fps: float = 0.0):
        super().__init__(Path(path), start_frame=start_frame, loop=loop)
        self.path = Path(path)
        self.topics = (topic,) if topic else BAG_IMAGE_TOPICS
        self.topic: str | None = None
        self.fps = float(fps) if fps else None
        self._it = None

    def _open(self) -> None:
        _check_file(self.path)
        self._start_iter()
        self._pending = self._decode()
        if self._pending is None:
            raise SourceError(f"{self.path}: no messages on {self.topic}")

    def _start_iter(self) -> None:
        try:
            from facecap_common.bag import BagReader
        except ImportError as e:
            raise SourceError(f"{self.path}: cannot read bags ({e})") from None
        try:
            self._reader = BagReader(self.path)
            if self.topic is None:
                present = self._reader.topics()
                found = [t for t in self.topics if t in present]
                if not found:
                    raise SourceError(f"{self.path}: no image topic "
                                      f"({' or '.join(self.topics)}); the bag has "
                                      f"{', '.join(sorted(present)) or 'no topics'}")
                self.topic = found[0]  # the raw images when both were recorded
            if self.camera is None and BAG_CAMERA_INFO_TOPIC in self._reader.topics():
                from facecap_common.wire.camera_info import camera_info_from_msg
                first = next(iter(self._reader.messages(topics=[BAG_CAMERA_INFO_TOPIC])), None)
                if first is not None:
                    try:
                        self.camera = camera_info_from_msg(first[1])
                    except ValueError as e:          # a lens model facecap does not model
                        raise SourceError(f"{self.path}: {BAG_CAMERA_INFO_TOPIC}: {e}") from None
            self._it = iter(self._reader.messages(topics=[self.topic]))
        except SourceError:
            raise
        except FacecapError as e:
            raise SourceError(str(e)) from None
        self._next = 0

    def _decode(self) -> Frame | None:
        from facecap_common.wire.header import stamp_ns
        from facecap_common.wire.image import (ImageEncodingError, compressed_from_msg,
                                               image_from_msg)
        try:
            for topic, msg, log_time_ns, _publish_ns in self._it:
                try:
                    image = (compressed_from_msg(msg) if topic.endswith("/compressed")
                             else np.array(image_from_msg(msg)))
                except ImageEncodingError as e:
                    raise SourceError(f"{self.path}: {topic} message {self._next}: {e}") \
                        from None
                stamp = stamp_ns(msg.header) or int(log_time_ns)
                frame = Frame(image, self._next, stamp)
                self._next += 1
                return frame
        except FacecapError as e:
            raise SourceError(str(e)) from None
        return None

    def _read(self) -> Frame | None:
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        return self._decode()

    def _seek(self, index: int) -> None:
        if index < self._next or self._pending is None:
            self._close()
            self._start_iter()
            self._pending = self._decode()
        while self._pending is not None and self._pending.index < index:
            self._pending = self._decode()
        if self._pending is None:
            raise SourceError(f"{self.path}: start_frame {index} is past the end "
                              f"({self._next} frames on {self.topic})")

    def _close(self) -> None:
        close = getattr(getattr(self, "_reader", None), "close", None)
        if close is not None:
            close()
        self._it = None


# ------------------------------------------------------------------------------ choosing one
def open_source(uri, *, width: int = 0, height: int = 0, fps: float = 0.0, fourcc: str = "",
                start_frame: int = 0, loop: bool = False, topic: str = "") -> FrameSource:
    """Open the source a uri names: an int, a digit string or ``/dev/*`` is a V4L2 device, a
    directory an image folder, ``*.mcap`` a bag, any other file a video. Returns it opened.

    ``width``/``height``/``fourcc`` apply to devices; ``fps`` is the device rate, or the nominal
    rate of a folder (and overrides a video's header rate); ``topic`` chooses a bag's topic.
    """
    if isinstance(uri, bool) or uri is None or (isinstance(uri, str) and not uri.strip()):
        raise SourceError(f"no frame source given (got {uri!r}): use a device (/dev/video0 or "
                          f"0), a video file, an image folder or an .mcap bag")
    if isinstance(uri, int) or (isinstance(uri, str) and (uri.isdigit()
                                                           or uri.startswith("/dev/"))):
        src: FrameSource = DeviceSource(uri, width=width, height=height, fps=fps, fourcc=fourcc,
                                        start_frame=start_frame, loop=loop)
    else:
        path = Path(os.path.expanduser(str(uri)))
        if path.is_dir():
            src = ImageFolderSource(path, start_frame=start_frame, loop=loop, fps=fps)
        elif path.suffix.lower() == ".mcap":
            src = BagSource(path, start_frame=start_frame, loop=loop, topic=topic, fps=fps)
        elif not path.exists():
            raise SourceError(f"{path}: no such file or folder")
        else:
            src = VideoFileSource(path, start_frame=start_frame, loop=loop, fps=fps)
        ignored = [k for k, v in (("width", width), ("height", height), ("fourcc", fourcc)) if v]
        if ignored:
            src.notes.append(f"{src.name}: {', '.join(ignored)} apply to a camera device only; "
                             f"ignored")
    return src.open()


class FramePastEndError(SourceError):
    """The frame asked for lies beyond the end of the source."""


def read_frame(uri, index: int) -> tuple[np.ndarray, int | None]:
    """Frame ``index`` of a video, image folder or bag (a device: its next frame) as a BGR
    image (H, W, 3), with the source's frame count (None when unknown): the one frame the set-up
    tools (``facecap detect``, the ``facecap label`` pages) work on. One-line
    :class:`SourceError` when it cannot be read, :class:`FramePastEndError` past the end."""
    src = open_source(uri, start_frame=index)
    try:
        got = src.read()
    finally:
        src.close()
    if got is None:
        count = f" (it has {src.frame_count} frames)" if src.frame_count else ""
        raise FramePastEndError(f"{uri}: frame {index} is past the end{count}")
    return got.image, src.frame_count


# ------------------------------------------------------------------------------------- pacing
def parse_rate(rate, where: str = "rate") -> str | float:
    """:func:`facecap_common.session.parse_rate` (``"realtime"``, ``"max"`` or a positive float,
    Hz), raising :class:`SourceError` instead of ``SessionError``."""
    try:
        return _parse_rate(rate, where=where)
    except SessionError as e:
        raise SourceError(str(e)) from None


class Pacer:
    """Releases frames on absolute deadlines, so the schedule does not drift.

    * ``rate`` a float: frame k is due at ``t0 + k / rate``.
    * ``"realtime"``: at the source's pace: a live device paces itself (no waiting); frames with
      recorded stamps (a bag) are due at ``t0 + (stamp - stamp0)``; other sources at
      ``t0 + k / fps``.
    * ``"max"``: no waiting.

    ``t0`` is the time the first frame is released. A frame released more than ``slack`` periods
    after its deadline counts as *late* and the schedule is re-anchored on it (no burst to catch
    up); so is a recorded stamp that jumps backwards (a looping bag) or by more than ``max_gap_s``.
    ``clock`` (monotonic ns) and ``sleep`` (seconds) are injectable for tests and for stopping:
    a ``sleep`` that returns ``True`` (as ``threading.Event.wait`` does once the event is set)
    aborts the wait; :meth:`wait` then returns at once, the frame is not released and
    :attr:`stopped` is set.
    """

    def __init__(self, rate, *, fps: float | None = None, live: bool = False,
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], object] = time.sleep, slack: float = 1.0,
                 max_gap_s: float = 1.0):
        self.rate = parse_rate(rate)
        self.clock, self.sleep = clock, sleep
        self.period_ns: int | None = None
        self.use_stamps = False
        if isinstance(self.rate, float):
            self.period_ns = round(1e9 / self.rate)
        elif self.rate == "realtime" and not live:
            self.use_stamps = True  # per frame: stamps if the frame has one, else fps
            self.period_ns = round(1e9 / (fps or DEFAULT_FPS))
        self.slack_ns = int(slack * (self.period_ns or 0))
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.late = 0       #: frames released later than their deadline + slack
        self.released = 0
        self.stopped = False  #: a sleep reported a stop (see the class docstring)
        self._t0: int | None = None
        self._k = 0          # frames since the anchor
        self._stamp0: int | None = None
        self._last_stamp: int | None = None

    @classmethod
    def for_source(cls, rate, source: FrameSource, **kw) -> "Pacer":
        return cls(rate, fps=source.fps, live=source.live, **kw)

    def deadline(self, frame: Frame) -> int | None:
        """The monotonic time (ns) at which ``frame`` is due; ``None``: release at once."""
        if self.period_ns is None:
            return None
        if self._t0 is None:
            return self.clock()
        if self.use_stamps and frame.stamp_ns is not None and self._stamp0 is not None:
            gap = frame.stamp_ns - (self._last_stamp if self._last_stamp is not None
                                    else frame.stamp_ns)
            if gap < 0 or gap > self.max_gap_ns:
                return self.clock()  # re-anchored in wait()
            return self._t0 + (frame.stamp_ns - self._stamp0)
        return self._t0 + self._k * self.period_ns

    def wait(self, frame: Frame) -> int:
        """Block until ``frame`` is due; returns its lateness in ns (0 when on time, or stopped)."""
        due = self.deadline(frame)
        lateness = 0
        if due is not None:
            now = self.clock()
            while now < due:
                if self.sleep((due - now) / 1e9) is True:
                    self.stopped = True
                    return 0
                now = self.clock()
            lateness = now - due
            reanchor = self._t0 is None or lateness > self.slack_ns
            if self.use_stamps and frame.stamp_ns is not None and self._last_stamp is not None:
                gap = frame.stamp_ns - self._last_stamp
                reanchor = reanchor or gap < 0 or gap > self.max_gap_ns
            if self._t0 is not None and lateness > self.slack_ns:
                self.late += 1
            if reanchor:
                self._t0, self._k, self._stamp0 = now, 0, frame.stamp_ns
            self._last_stamp = frame.stamp_ns
            self._k += 1
        self.released += 1
        return lateness
