"""``sensor_msgs/Image`` (bgr8 / rgb8 / mono8) and ``sensor_msgs/CompressedImage`` (jpeg, png)."""
from __future__ import annotations

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

_CHANNELS = {"bgr8": 3, "rgb8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4}


class ImageEncodingError(ValueError):
    """An image message is malformed or in an encoding facecap does not read."""


def image_to_msg(bgr: np.ndarray, header, encoding: str = "bgr8") -> Image:
    """Pack an HxWx3 uint8 BGR array (HxW for mono8) into an Image."""
    img = np.ascontiguousarray(bgr, dtype=np.uint8)
    msg = Image()
    msg.header = header
    msg.height, msg.width = int(img.shape[0]), int(img.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(img.strides[0])
    msg.data = img.tobytes()  # bytes, not an array (PLATFORM.md: 0.05 ms instead of 70 ms)
    return msg


def image_from_msg(msg: Image) -> np.ndarray:
    """Unpack an Image into an HxWx3 uint8 BGR array (a copy-free view where possible)."""
    ch = _CHANNELS.get(msg.encoding)
    if ch is None:
        raise ImageEncodingError(f"encoding '{msg.encoding}' is not supported "
                                 f"(use one of {', '.join(_CHANNELS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if step < w * ch or len(msg.data) < h * step or h == 0 or w == 0:
        raise ImageEncodingError(f"{w}x{h} {msg.encoding} image with step {step} does not fit "
                                 f"its {len(msg.data)} data bytes")
    buf = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, bytes) else msg.data,
                        dtype=np.uint8, count=h * step).reshape(h, step)
    img = buf[:, : w * ch].reshape(h, w, ch) if ch > 1 else buf[:, :w]
    if msg.encoding == "bgr8":
        return img
    code = {"rgb8": cv2.COLOR_RGB2BGR, "mono8": cv2.COLOR_GRAY2BGR,
            "bgra8": cv2.COLOR_BGRA2BGR, "rgba8": cv2.COLOR_RGBA2BGR}[msg.encoding]
    return cv2.cvtColor(img, code)


def encode_image(bgr: np.ndarray, fmt: str = "jpeg", quality: int = 90) -> bytes:
    """The bytes of a BGR array encoded as ``jpeg`` (at ``quality``) or ``png``."""
    ext, params = (".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(quality)]) if fmt == "jpeg" \
        else (".png", [])
    ok, buf = cv2.imencode(ext, bgr, params)
    if not ok:
        raise ImageEncodingError(f"cannot encode image as {fmt}")
    return buf.tobytes()


def compressed_to_msg(bgr: np.ndarray | bytes, header, fmt: str = "jpeg", quality: int = 90
                      ) -> CompressedImage:
    """The ``<topic>/compressed`` CompressedImage (image_transport style) of a BGR array, or of
    bytes already encoded in ``fmt`` (:func:`encode_image`)."""
    msg = CompressedImage()
    msg.header = header
    msg.format = f"bgr8; {fmt} compressed bgr8"
    msg.data = bgr if isinstance(bgr, bytes) else encode_image(bgr, fmt, quality)
    return msg


def compressed_payload(msg: CompressedImage) -> tuple[bytes, str]:
    """The encoded bytes of a CompressedImage and their media type (``image/jpeg`` or
    ``image/png``, from ``format``), not decoded: a viewer passes them through."""
    fmt = msg.format.lower()
    media = "image/png" if "png" in fmt else "image/jpeg" if ("jpeg" in fmt or "jpg" in fmt
                                                             or not fmt) else None
    if media is None:
        raise ImageEncodingError(f"CompressedImage format '{msg.format}' is neither jpeg nor png")
    data = msg.data
    return (data if isinstance(data, bytes) else bytes(data)), media


def compressed_from_msg(msg: CompressedImage) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageEncodingError(f"cannot decode CompressedImage (format '{msg.format}')")
    return img
