"""The live flight over the Foxglove WebSocket protocol (``arc-bridge --foxglove PORT``).

The server is foxglove-sdk's, started on the recorder's own SDK context: every channel the
recorder registers for the MCAP file is advertised to the connected clients with the same
topic, encoding and schema, and every message written to the log goes to the clients that
subscribed to its channel, with its simulated time as the log time. The SDK does the sending
on threads of its own; a client that falls behind loses its oldest messages (the server's
backlog), the recorder never waits for it.

Two things differ from the file:

- the decoded ``mavlink/<MESSAGE>`` channels are not served: the recorder decodes the frames
  only once the flight is over (doing it live would slow a lockstep flight), so they would come
  as a burst after the end. The raw frames (``arc/fsw/mavlink``, ...) are served as they come.
- the server publishes its clock (the ``time`` capability): simulated time, once for each new
  time the flight reaches, so Foxglove's plots run on the flight's time, faster than the wall
  clock in lockstep, and not on the time messages happen to arrive.

A client that stops reading costs the flight nothing but its own messages; at the end the
bridge waits for it at most ``STOP_TIMEOUT_S`` (the SDK's own stop would wait for ever).
"""

from __future__ import annotations

import threading

import foxglove
from foxglove.websocket import Capability

from bridge.wire import contract as c

DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection
DEFAULT_HOST = "127.0.0.1"  # loopback: the flight is not shown to the network unless asked
LIVE_TEXT = "Foxglove live on"  # arc-bridge's line on stderr, with the server's URL
SERVER_NAME = "arc-sitl"
STOP_TIMEOUT_S = 2.0  # how long the end of a flight waits for the clients' connections to close
# Per client, the messages queued beyond this many drop the oldest; the control plane (the
# clock) has a queue of the same size, and a client that lets it fill is disconnected. The clock
# ticks once a sample, some thousands of times a second of wall time in lockstep: this is
# seconds of a stalled client, where the SDK's default (1024) is a fraction of one.
BACKLOG = 16384


class LiveError(RuntimeError):
    """The server could not start (the port is taken, the host is not this machine's)."""


def _served(channel) -> bool:
    return not channel.topic.startswith(f"{c.MAVLINK_DECODED_PREFIX}/")


class LiveServer:
    """Serves a ``Recorder``'s channels live for as long as it runs."""

    def __init__(self, recorder, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        # every channel advertised at once: a viewer's panels subscribe before the flight
        # starts and miss none of it (and no subscription crosses its channel's advertisement)
        recorder.declare_channels()
        try:
            self.server = foxglove.start_server(
                name=SERVER_NAME, host=host, port=port, capabilities=[Capability.Time],
                context=recorder.context, channel_filter=_served,
                message_backlog_size=BACKLOG)
        except Exception as exc:  # the SDK raises its own error type for a failed bind
            raise LiveError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.host, self.port = host, self.server.port
        self.url = f"ws://{host}:{self.port}"
        # the flight has reached this time [ns]: the clients' clock follows (the caller calls
        # it once for each new time, on the hot path: the native method itself)
        self.time = self.server.broadcast_time
        self.stopped = False

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Stop serving; False when a client kept the server from closing in ``timeout_s``.

        The SDK's ``stop`` closes each connection in order and waits for it, without end
        for a client that has stopped reading: it runs on a thread of its own here, and the
        process ends without it (the kernel closes what is left)."""
        if self.stopped:
            return True
        self.stopped = True
        closing = threading.Thread(target=self.server.stop, daemon=True, name="foxglove-stop")
        closing.start()
        closing.join(timeout_s)
        return not closing.is_alive()
