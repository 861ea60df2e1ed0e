"""MCAP recording of the project's traffic, and reading it back.

Channels:

- every contract topic (``arc/plant/sensors/imu``, ...) as ``json`` with its JSON Schema from
  its message type (``bridge.wire.contract.Topics``): the payload is stored byte for byte as
  it was on the wire;
- ``arc/fsw/mavlink``: the raw MAVLink 2 frames byte for byte (message encoding ``mavlink2``,
  no schema; a viewer skips it);
- ``mavlink/<MESSAGE>``: each frame decoded to JSON with a schema built from pymavlink's field
  list and units, so Foxglove can plot ``mavlink/ACTUATOR_OUTPUT_STATUS.actuator[0]``.

Log and publish times are simulated time in nanoseconds. The writer never reads a clock.
"""

from __future__ import annotations

import json
import resource
import shutil
from pathlib import Path
from typing import Any

import foxglove
import msgspec

from bridge.logs import SCENARIO_ATTACHMENT  # defined with the reader, which needs it too
from bridge.wire import contract as c
from bridge.wire.mavlink import command_fields_of, split_frames

CHUNK_SIZE = 256 * 1024  # the recorder node's; what a crash can lose is the open chunk
BULK_CHUNK_SIZE = 1024 * 1024  # in-process runs: fewer, larger chunks are cheaper
MAVLINK_ENCODING = "mavlink2"


class RecordError(OSError):
    """The log cannot be written any more (its disk is full, or the file may not grow). What
    was written before stays readable up to its last complete chunk (``bridge.logs``)."""


def _json_type(value: Any) -> dict[str, Any]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, list | tuple):
        return {"type": "array", "items": _json_type(value[0]) if value else {}}
    return {}


def mavlink_schema(msg) -> dict[str, Any]:
    d = msg.to_dict()
    units = getattr(msg, "fieldunits_by_name", {}) or {}
    props = {}
    for name, value in d.items():
        prop = _json_type(value)
        if units.get(name):
            prop["description"] = f"[{units[name]}]"
        props[name] = prop
    return {"title": f"mavlink.{msg.get_type()}", "type": "object", "properties": props}


def mavlink_json(msg) -> bytes:
    return msgspec.json.encode(msg.to_dict())  # NaN and inf become null


class Recorder:
    """Writes one MCAP file. Channels are registered on first use.

    Writing goes through foxglove-sdk, whose MCAP writer is native code: about 2 us a message
    against about 7.5 us for the pure-Python ``mcap`` writer, which is the difference between
    an in-process flight at 200 times real time and one well below it. Reading stays with
    ``mcap``. Each recorder has its own SDK context, so two recorders never share channels.
    """

    def __init__(self, path: Path | str, metadata: dict[str, str] | None = None,
                 chunk_size: int = CHUNK_SIZE, topics: dict[str, type] | None = None):
        self.path = Path(path)
        self.chunk_size = chunk_size
        # the message type of each JSON key, for its channel's schema (a key not in it is
        # recorded without one)
        self.topics = dict(c.COMMON_TOPICS if topics is None else topics)
        self._ctx = foxglove.Context()
        # LZ4: measured here, zstd's compression of each chunk cost a flight loop running in
        # the same process about 1.5 times what LZ4's did, for a third smaller files.
        options = foxglove.mcap.MCAPWriteOptions(
            compression=foxglove.mcap.MCAPCompression.Lz4, chunk_size=chunk_size)
        self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=True,
                                          context=self._ctx, writer_options=options)
        self._channels: dict[str, foxglove.Channel] = {}
        # bytes go straight to the native channel: the Python wrapper's log() only dispatches
        # on the message's type, and costs more than the write itself
        self._log: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.closed = False
        self.error: str | None = None  # why the log cannot be written any more
        if metadata:
            self._writer.write_metadata("run", {k: str(v) for k, v in metadata.items()})

    @property
    def context(self) -> foxglove.Context:
        """The SDK context the channels log to: a live server started on it serves them too
        (``bridge.live``)."""
        return self._ctx

    def _channel(self, topic: str, encoding: str, schema: dict | None) -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is None:
            if schema is not None:
                sdk_schema = foxglove.Schema(name=schema.get("title", topic),
                                             encoding="jsonschema",
                                             data=json.dumps(schema).encode())
            else:  # MCAP: an empty schema encoding means "no schema available"
                sdk_schema = foxglove.Schema(name=encoding, encoding="", data=b"")
            ch = foxglove.Channel(topic, message_encoding=encoding, schema=sdk_schema,
                                  context=self._ctx)
            self._channels[topic] = ch
            self._log[topic] = ch.base.log
        return ch

    def declare_channels(self) -> None:
        """Register now every channel the flight can have but the decoded ``mavlink/*``: a live
        server on this context (``bridge.live``) then advertises them all to a client as it
        connects, before their first message. The file is the same either way: the SDK writes
        a channel into it with its first message."""
        for topic, cls in self.topics.items():
            self._channel(topic, "json", cls.json_schema())
        for topic in c.RAW_MAVLINK_TOPICS:
            self._channel(topic, MAVLINK_ENCODING, None)
    def _failed(self, exc: Exception) -> RecordError:
        """The writer's failure as a RecordError; every later write is refused at once (the
        writer takes none after a failed one)."""
        if self.error is None:
            self.error = (f"cannot write the log {self.path} any more: {self._cause()} ({exc}); "
                          f"it holds the flight up to its last complete chunk")
        return RecordError(self.error)

    def _cause(self) -> str:
        """What most likely stopped the writes: foxglove's error does not carry the errno."""
        try:
            free = shutil.disk_usage(self.path.resolve().parent).free
            size = self.path.stat().st_size
        except OSError as exc:
            return exc.strerror or str(exc)
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if limit != resource.RLIM_INFINITY and size + self.chunk_size >= limit:
            return f"the file is at this process's size limit ({limit} bytes, RLIMIT_FSIZE)"
        if free < 2 * self.chunk_size:
            return f"its disk is full ({free} bytes free)"
        return f"{free} bytes free on its disk"

    def write(self, topic: str, t_ns: int, data: bytes, encoding: str = "json",
              schema: dict | None = None) -> None:
        log = self._log.get(topic)
        if log is None:
            if self.error is not None:
                raise RecordError(self.error)
            self._channel(topic, encoding, schema)
            log = self._log[topic]
        try:
            log(data, t_ns, None)
        except RuntimeError as exc:  # foxglove's I/O error
            raise self._failed(exc) from None
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_contract(self, topic: str, t_ns: int, data: bytes) -> None:
        log = self._log.get(topic)
        if log is None:
            if self.error is not None:
                raise RecordError(self.error)
            cls = self.topics.get(topic)
            self._channel(topic, "json", cls.json_schema() if cls is not None else None)
            log = self._log[topic]
        try:
            log(data, t_ns, None)
        except RuntimeError as exc:
            raise self._failed(exc) from None
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_mavlink_decoded(self, t_ns: int, decoded: list) -> None:
        for msg in decoded:
            topic = f"{c.MAVLINK_DECODED_PREFIX}/{msg.get_type()}"
            schema = mavlink_schema(msg) if topic not in self._channels else None
            self.write(topic, t_ns, mavlink_json(msg), "json", schema)

    def write_frames_decoded(self, t_ns: int, data: bytes, decoder) -> None:
        """The decoded copies of a payload of whole frames: the two command frames by
        ``command_fields_of`` once their channel exists (counted and sequence-watched by
        ``decoder`` all the same), everything else (and the first of each, whose schema comes
        from pymavlink's message) through ``decoder``."""
        for _msgid, frame in split_frames(data):
            fast = command_fields_of(frame)
            if fast is not None:
                topic = f"{c.MAVLINK_DECODED_PREFIX}/{fast[0]}"
                if topic in self._channels:
                    self.write(topic, t_ns, msgspec.json.encode(fast[1]), "json")
                    decoder.count_read(frame)
                    continue
            self.write_mavlink_decoded(t_ns, decoder.feed(frame))

    def attach_scenario(self, sc) -> None:
        """Store the scenario file and the data files it names (a loaded ``Scenario``), so
        the log alone can be replayed (``bridge.replay``) wherever it is read."""
        files = [sc.source, *sc.data_files()]
        for f in files:
            self.attach(f"{SCENARIO_ATTACHMENT}/{f.name}", f.read_bytes())

    def attach(self, name: str, data: bytes) -> None:
        media = "application/toml" if name.endswith(".toml") else "text/plain"
        self._writer.attach(log_time=0, create_time=0, name=name, media_type=media, data=data)

    def flush(self) -> None:
        """Write out the open chunk (and everything before it) now."""
        if self.error is not None:
            raise RecordError(self.error)
        try:
            self._writer.flush()
        except RuntimeError as exc:
            raise self._failed(exc) from None

    def close(self) -> None:
        """Finish the file. After a failed write this only lets go of it: what is on disk is
        what there is."""
        if not self.closed:
            self.closed = True
            try:
                self._writer.close()
            except RuntimeError as exc:
                if self.error is None:
                    raise self._failed(exc) from None
            finally:
                for ch in self._channels.values():
                    ch.close()
