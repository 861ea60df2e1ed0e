"""The HIL line under ``bridge.hil.HilLink``: a serial port or a socket, each with a reader and
a writer thread, so the bridge's main loop never waits on it.

``write`` never waits: it queues the frames for the writer thread, and when the queue is full
(a flight computer that stopped reading, a line slower than the traffic) the frames are dropped
and counted, as bytes a UART's full buffer loses. The reader thread hands every chunk it reads
to ``on_bytes`` as it comes: on a serial port and a TCP stream whatever arrived, on UDP one
whole datagram per call (``datagrams``), which is how ``bridge.wire.ingress.Inbound`` takes
them.

The sockets are Python's own rather than pymavlink's ``mavutil`` connections, whose
non-blocking TCP ``write`` drops the rest of a partial send without a word (a cut frame in the
stream), whose ``tcp:`` connects in the constructor, sleeping between attempts, and whose
``udpin:`` answers every address that ever spoke. Here a ``tcp:`` line connects, and connects
again, from its reader thread; a ``tcpin:`` line takes a new connection whenever one comes (a
flight computer that restarted) and drops the old one; ``udpin:`` answers whoever spoke last,
as a MAVLink peer on UDP does. The strings are pymavlink's (``bridge.wire.hil_protocol.
parse_link``).
"""

from __future__ import annotations

import queue
import select
import socket
import threading
import time
from collections.abc import Callable

from bridge.wire.hil_protocol import HilError, LinkSpec, open_serial, parse_link


class Line:
    """The queue and the two threads; a subclass opens the port and says how to read and send.
    ``_read()`` returns what came within about 0.1 s (b"" for nothing) and raises ``OSError``
    when the port cannot be read for now; ``_send(data)`` returns False when it was dropped."""

    QUEUE_FRAMES = 64  # about 0.3 s of the HIL traffic at 100 Hz
    datagrams = False

    def __init__(self, on_bytes: Callable[[bytes], None], name: str):
        self.on_bytes = on_bytes
        self.name = name
        self.bytes_in = self.bytes_out = self.write_timeouts = self.queue_full = 0
        self._stop = threading.Event()
        self._out: queue.Queue[bytes] = queue.Queue(maxsize=self.QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"{name}-reader")
        self._writer = threading.Thread(target=self._write_loop, daemon=True,
                                        name=f"{name}-writer")

    def _start(self) -> None:
        self._thread.start()
        self._writer.start()

    @property
    def ready(self) -> bool:
        """Whether what is written now has somewhere to go."""
        return True

    def write(self, data: bytes) -> bool:
        """Queue ``data`` for the line; False (and counted) when the queue is full."""
        try:
            self._out.put_nowait(data)
        except queue.Full:
            self.queue_full += 1
            return False
        return True

    def _write_loop(self) -> None:
        while True:
            try:
                data = self._out.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            if self._send(data):
                self.bytes_out += len(data)

    def flush(self, timeout_s: float = 1.0) -> None:
        """Wait (at most ``timeout_s``) until what was queued has gone to the port."""
        deadline = time.monotonic() + timeout_s
        while not self._out.empty() and time.monotonic() < deadline:
            time.sleep(0.005)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._read()
            except (OSError, ValueError, TypeError):
                if self._stop.wait(0.1):
                    return
                continue
            if data:
                self.bytes_in += len(data)
                self.on_bytes(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._writer.join(timeout=2.0)
        self._close()

    def counters(self) -> dict[str, int]:
        return {}

    # --- the port -----------------------------------------------------------------------------

    def _read(self) -> bytes:
        raise NotImplementedError

    def _send(self, data: bytes) -> bool:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError


class SerialLine(Line):
    """A serial port (pyserial). Whatever was left in the port's input from an earlier session
    is discarded on opening, so a flight never acts on another flight's bytes."""

    def __init__(self, device: str, baud: int, on_bytes: Callable[[bytes], None],
                 write_timeout_s: float = 0.5, name: str = "serial"):
        super().__init__(on_bytes, name)
        self.port = open_serial(device, baud, write_timeout_s)
        self.device, self.baud = device, baud
        self.url = f"{device}:{baud}"
        self._start()

    def _send(self, data: bytes) -> bool:
        import serial

        try:
            self.port.write(data)
        except (serial.SerialTimeoutException, serial.SerialException, OSError):
            self.write_timeouts += 1
            return False
        return True

    def _read(self) -> bytes:
        ready, _, _ = select.select([self.port.fileno()], [], [], 0.1)
        if not ready:
            return b""
        try:
            return self.port.read(self.port.in_waiting or 1)
        except Exception as exc:  # pyserial: device gone (a pty whose other end closed)
            raise OSError(str(exc)) from None

    def _close(self) -> None:
        self.port.close()


class SocketLine(Line):
    """A UDP or TCP socket line (``LinkSpec`` of a socket kind). ``url`` names it with the
    port it really has (a listening line of port 0 gets a free one)."""

    CONNECT_RETRY_S = 0.2  # tcp: between two attempts to reach a flight software that listens

    def __init__(self, spec: LinkSpec, on_bytes: Callable[[bytes], None],
                 write_timeout_s: float = 0.5, name: str = "socket"):
        super().__init__(on_bytes, name)
        self.spec = spec
        self.datagrams = spec.kind in ("udpin", "udpout")
        self.write_timeout_s = write_timeout_s
        self.write_no_peer = self.connections = 0
        self._sock: socket.socket | None = None  # udp: the socket; tcpin: the listener
        self._conn: socket.socket | None = None  # tcp: the connection in use
        self._peer = None  # udp: where frames go
        family, kind, addr = self._resolve(spec)
        self._addr = addr
        try:
            if spec.kind == "tcp":  # connected by the reader thread
                self._family = family
            else:
                sock = socket.socket(family, kind)
                try:
                    if spec.kind == "udpout":
                        self._peer = addr
                    else:
                        if spec.kind == "tcpin":
                            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                        sock.bind(addr)
                        if spec.kind == "tcpin":
                            sock.listen(1)
                    sock.settimeout(write_timeout_s)
                except OSError:
                    sock.close()
                    raise
                self._sock = sock
                if spec.kind != "udpout":
                    self.spec = spec._replace(port=sock.getsockname()[1])
        except OSError as exc:
            raise HilError(f"cannot {'listen on' if spec.kind in ('udpin', 'tcpin') else 'open'}"
                           f" {spec.url}: {exc.strerror or exc}") from None
        self.url = self.spec.url
        self._start()

    @staticmethod
    def _resolve(spec: LinkSpec):
        kind = socket.SOCK_STREAM if spec.kind.startswith("tcp") else socket.SOCK_DGRAM
        try:
            family, kind, _, _, addr = socket.getaddrinfo(spec.host, spec.port, type=kind)[0]
        except (socket.gaierror, UnicodeError) as exc:
            raise HilError(f"{spec.url}: cannot resolve {spec.host}: {exc}") from None
        return family, kind, addr

    @property
    def ready(self) -> bool:
        return (self._conn if self.spec.kind.startswith("tcp") else self._peer) is not None

    # --- writer thread ------------------------------------------------------------------------

    def _send(self, data: bytes) -> bool:
        try:
            if self.datagrams:
                peer = self._peer
                if peer is None:  # udpin: no flight software has spoken yet
                    self.write_no_peer += 1
                    return False
                self._sock.sendto(data, peer)
            else:
                conn = self._conn
                if conn is None:
                    self.write_no_peer += 1
                    return False
                conn.sendall(data)
        except OSError:  # a timeout (a peer that stopped reading), a reset, a refused datagram
            self.write_timeouts += 1
            return False
        return True

    # --- reader thread ------------------------------------------------------------------------

    def _read(self) -> bytes:
        if self.datagrams:
            if not select.select([self._sock], [], [], 0.1)[0]:
                return b""
            try:
                data, sender = self._sock.recvfrom(65536)
            except ConnectionRefusedError:  # ICMP for a datagram sent before the peer listened
                return b""
            if self.spec.kind == "udpin":
                self._peer = sender  # answer whoever spoke last
            return data
        if self._conn is None and self.spec.kind == "tcp":
            self._connect()
            return b""
        watch = [s for s in (self._sock, self._conn) if s is not None]
        ready = select.select(watch, [], [], 0.1)[0]
        if self._sock is not None and self._sock in ready:  # tcpin: a (new) flight software
            conn, _ = self._sock.accept()
            self._take(conn)
            return b""
        if self._conn is None or self._conn not in ready:
            return b""
        try:
            data = self._conn.recv(65536)
        except OSError:
            data = b""
        if not data:  # closed by the peer: wait for it again
            self._drop_conn()
        return data

    def _connect(self) -> None:
        conn = socket.socket(self._family, socket.SOCK_STREAM)
        conn.settimeout(self.CONNECT_RETRY_S)
        try:
            conn.connect(self._addr)
        except OSError:
            conn.close()
            self._stop.wait(self.CONNECT_RETRY_S)
            return
        self._take(conn)

    def _take(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(self.write_timeout_s)
        old, self._conn = self._conn, conn
        self.connections += 1
        if old is not None:
            old.close()

    def _drop_conn(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()

    def counters(self) -> dict[str, int]:
        out = {"dropped_hil_write_no_peer": self.write_no_peer}
        if not self.datagrams:
            out["hil_connections"] = self.connections
        return out

    def _close(self) -> None:
        self._drop_conn()
        if self._sock is not None:
            self._sock.close()


def open_line(link: str | LinkSpec, on_bytes: Callable[[bytes], None],
              name: str = "hil") -> Line:
    """The line a ``--hil`` string names (``parse_link``); one that cannot be opened is a
    ``HilError`` naming it."""
    spec = parse_link(link) if isinstance(link, str) else link
    if spec.is_socket:
        return SocketLine(spec, on_bytes, name=name)
    return SerialLine(spec.device, spec.baud, on_bytes, name=name)
