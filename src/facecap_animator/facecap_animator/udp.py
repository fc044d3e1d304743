"""A UDP link to one receiver that never raises: problems become one-line states (no rclpy).

The senders (VMC, Live Link Face) stream to a receiver that may not be running, on a host name
that may not resolve, from a local port that may be taken. None of these must stop the node:
:meth:`UdpLink.send` swallows the ``OSError`` and keeps a :attr:`UdpLink.problem` line, returning
a message only when the state changes (a new problem, or recovery), so the node logs one line per
change instead of one per frame. It retries opening the link every :data:`RETRY_S` seconds; host
names are resolved on a thread, so a slow resolver never stalls the node's callbacks.

The socket is *connected* to the receiver: Linux then reports an ICMP "port unreachable" (no
receiver listening there) as ``ECONNREFUSED`` on a later send, which becomes the problem
"no receiver listening"; the packets are simply dropped meanwhile, as UDP does.
"""
from __future__ import annotations

import errno
import socket
import threading
import time
from typing import Callable, Iterable

# How often a link that could not be opened (host does not resolve, local port taken) is retried.
RETRY_S = 2.0
# connect() at start waits this long for the host name, so a bad name shows at once.
RESOLVE_WAIT_S = 1.0


class UdpLink:
    """Datagrams to ``host:port``; ``local_port`` 0 lets the system choose the source port."""

    def __init__(self, host: str, port: int, local_port: int = 0, *,
                 retry_s: float = RETRY_S, clock: Callable[[], float] = time.monotonic):
        self.host, self.port, self.local_port = host, int(port), int(local_port)
        self.where = f"{host}:{port}"
        self.retry_s = retry_s
        self._clock = clock
        self._sock: socket.socket | None = None
        self._next_try = 0.0
        self.problem: str | None = None
        self.sent = 0        # datagrams handed to the system
        self.failed = 0      # datagrams dropped because of a problem
        self._reported: str | None = None
        self._resolver: threading.Thread | None = None
        self._resolution: tuple | str | None = None
        self._failed_resolution: str | None = None

    def _resolve(self) -> None:
        """On a thread: the receiver's address, or the reason it does not resolve."""
        try:
            family, kind, proto, _, address = socket.getaddrinfo(
                self.host, self.port, type=socket.SOCK_DGRAM)[0]
            self._resolution = (family, kind, proto, address)
        except (OSError, UnicodeError) as e:
            reason = getattr(e, "strerror", None) or str(e)
            self._resolution = f"host {self.host!r} does not resolve ({reason})"

    def _address(self, wait: float = 0.0) -> tuple:
        """The resolved address; name resolution runs on a thread (a slow resolver must not
        stall the node's callbacks): OSError while it runs (the previous problem kept, so a
        retry logs nothing new) or when it failed."""
        if isinstance(self._resolution, tuple):
            return self._resolution
        if self._resolver is None or (not self._resolver.is_alive()
                                      and isinstance(self._resolution, str)):
            if self._resolver is not None:
                self._failed_resolution = self._resolution
            self._resolution = None
            self._resolver = threading.Thread(target=self._resolve, daemon=True,
                                              name=f"resolve {self.host}")
            self._resolver.start()
        self._resolver.join(timeout=wait)
        if self._resolver.is_alive():
            raise OSError(self.problem or self._failed_resolution
                          or f"host {self.host!r} is still resolving")
        if isinstance(self._resolution, str):
            raise OSError(self._resolution)
        return self._resolution

    def _open(self, wait: float = 0.0) -> None:
        self._next_try = self._clock() + self.retry_s
        family, kind, proto, address = self._address(wait)
        sock = socket.socket(family, kind, proto)
        try:
            if self.local_port:
                try:
                    sock.bind(("", self.local_port))
                except OSError as e:
                    if e.errno == errno.EADDRINUSE:
                        raise OSError(f"local port {self.local_port} is taken by another "
                                      "program") from None
                    raise OSError(f"cannot bind local port {self.local_port} "
                                  f"({e.strerror})") from None
            sock.setblocking(False)
            try:
                sock.connect(address)
            except OSError as e:
                raise OSError(f"cannot reach {self.where} ({e.strerror})") from None
        except OSError:
            sock.close()
            raise
        self._sock = sock

    def connect(self) -> str | None:
        """Open the link now (at start, so a bad host or port shows at once); returns a line to
        log when that failed."""
        if self._sock is None:
            try:
                self._open(wait=RESOLVE_WAIT_S)
            except OSError as e:
                self.problem = str(e)
        return self._state_change()

    def send(self, datagrams: Iterable[bytes]) -> str | None:
        """Send the datagrams in order; returns a line to log when the link's state changed."""
        datagrams = list(datagrams)
        if self._sock is None and self._clock() >= self._next_try:
            try:
                self._open()
            except OSError as e:
                self.problem = str(e)
        if self._sock is None:
            self.failed += len(datagrams)
            return self._state_change()
        refused, problem = False, None
        for d in datagrams:
            try:
                self._sock.send(d)
            except ConnectionRefusedError:
                # the ICMP "port unreachable" of an earlier datagram; this one may go through
                refused = True
                try:
                    self._sock.send(d)
                except OSError:
                    self.failed += 1
                    continue
            except BlockingIOError:
                self.failed += 1      # socket buffer full: drop rather than stall the node
                continue
            except OSError as e:
                self.failed += 1
                problem = f"cannot send to {self.where} ({e.strerror or e})"
                self.close()
                self._next_try = self._clock() + self.retry_s
                break
            self.sent += 1
        if problem is None and refused:
            problem = f"no receiver listening at {self.where} (connection refused)"
        self.problem = problem
        return self._state_change()

    def _state_change(self) -> str | None:
        if self.problem == self._reported:
            return None
        self._reported = self.problem
        if self.problem is None:
            return f"{self.where}: sending"
        return f"{self.where}: {self.problem}; the node keeps running and retries"

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
