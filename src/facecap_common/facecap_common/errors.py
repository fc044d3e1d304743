"""One exception base for facecap; every message names the file, key, topic or device at fault."""


class FacecapError(Exception):
    """Base of every error facecap reports to a user as a single line."""


class SessionError(FacecapError, ValueError):
    """The session file (or a file it points to) is missing or malformed."""


class SourceError(FacecapError):
    """A frame source (device, video file, image folder, bag) cannot be opened or read."""


class BagError(FacecapError):
    """An MCAP bag cannot be written or read."""
