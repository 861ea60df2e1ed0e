"""Reading MCAP logs, whole or cut short.

Every reader in the project goes through ``read``: it streams the file record by record, so a
log whose recorder was killed mid-flight (no summary, no footer, a last chunk half written)
still yields everything up to its last complete chunk, and says that it was truncated.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

SCENARIO_ATTACHMENT = "scenario"  # attachments scenario/<file>: the flight's scenario files


class LogError(ValueError):
    """A log that cannot be used, with the reason in one line."""


@dataclass
class Log:
    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)  # topic, time, data
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)
    complete: bool = False  # the file ended with its footer
    problem: str = ""  # why reading stopped early, when it did

    def topic_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for topic, _, _ in self.messages:
            counts[topic] = counts.get(topic, 0) + 1
        return dict(sorted(counts.items()))

    def by_topic(self, *topics: str) -> list[tuple[str, int, bytes]]:
        want = set(topics)
        return [m for m in self.messages if m[0] in want]


def read(path: Path | str) -> Log:
    path = Path(path)
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise LogError(f"{path}: {exc.strerror}") from None
    log = Log(path)
    with fh:
        try:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Message):
                    ch = log.channels.get(rec.channel_id)
                    topic = ch.topic if ch else f"<channel {rec.channel_id}>"
                    log.messages.append((topic, rec.log_time, rec.data))
                elif isinstance(rec, Channel):
                    log.channels[rec.id] = rec
                elif isinstance(rec, Schema):
                    log.schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    log.metadata.setdefault(rec.name, {}).update(rec.metadata)
                elif isinstance(rec, Attachment):
                    log.attachments.append(rec)
                elif isinstance(rec, DataEnd | Footer):
                    log.complete = True
        # cut short, or garbage at the end (a record header cut inside is a struct.error)
        except (McapError, EOFError, ValueError, struct.error) as exc:
            log.problem = f"{type(exc).__name__}: {exc}".rstrip(": ")
    if not log.messages and not log.channels:
        raise LogError(f"{path}: not an MCAP log, or nothing in it could be read"
                       + (f" ({log.problem})" if log.problem else ""))
    if log.complete:
        log.problem = ""
    return log


def scenario_of(log: Log, dest: Path):
    """The scenario a log was flown with: the files stored in it written to ``dest`` and
    loaded, with the run's ``--imu-rate`` override applied as it was flown."""
    from bridge.wire import scenario as scn

    dest.mkdir(parents=True, exist_ok=True)
    toml = None
    for a in log.attachments:
        if a.name.startswith(f"{SCENARIO_ATTACHMENT}/"):
            f = dest / Path(a.name).name
            f.write_bytes(a.data)
            if f.suffix == ".toml":
                toml = f
    if toml is None:
        raise LogError(f"{log.path}: no scenario attachment ({SCENARIO_ATTACHMENT}/*.toml): "
                       "recorded by an older version or another tool")
    sc = scn.load(str(toml))
    rate = log.metadata.get("run", {}).get("imu_rate_hz")
    return scn.with_overrides(sc, imu_rate_hz=int(rate)) if rate else sc


def flight_scenario(log: Log):
    """The scenario a log was flown with (``scenario_of``), its files written to a folder
    of this process's that lasts until it exits: a vehicle may read its data files (a drag
    table, say) whenever it is configured, not only when the scenario is loaded."""
    import atexit
    import shutil
    import tempfile

    global _SCENARIO_DIR
    if _SCENARIO_DIR is None:
        _SCENARIO_DIR = Path(tempfile.mkdtemp(prefix="arc-sitl-scenario-"))
        atexit.register(shutil.rmtree, _SCENARIO_DIR, ignore_errors=True)
    return scenario_of(log, Path(tempfile.mkdtemp(dir=_SCENARIO_DIR)))


_SCENARIO_DIR: Path | None = None


def decoded_one(log: Log, topic: str, cls, data: bytes):
    """One message of ``topic`` decoded as ``cls``; a LogError naming the topic if it does not
    match."""
    from bridge.wire.contract import ContractError

    try:
        return cls.decode(data)
    except ContractError as exc:
        raise LogError(f"{log.path}: {topic}: a message does not match this version's "
                       f"contract: {exc}") from None


def decoded(log: Log, topic: str, cls) -> list:
    """The messages of ``topic`` decoded as ``cls`` (the contract's structs, so a field that
    is not there is an error, not a silent None), in ``seq`` order when they have one."""
    from bridge.wire.contract import ContractError

    try:
        out = [cls.decode(d) for _, _, d in log.by_topic(topic)]
    except ContractError as exc:
        raise LogError(f"{log.path}: {topic}: a message does not match this version's "
                       f"contract: {exc}") from None
    if out and hasattr(out[0], "seq"):
        out.sort(key=lambda m: m.seq)
    return out


def truth_rows(log: Log, topics=None, at_least: int = 10) -> list:
    """The plant's truth records of a log, decoded with the vehicle's truth type (from the
    log's scenario unless ``topics`` is given), in sequence order; a LogError when there are
    fewer than ``at_least``."""
    from bridge.wire import contract as c

    topics = topics or c.topics(flight_scenario(log))
    rows = decoded(log, c.KEY_TRUTH, topics.truth)
    if len(rows) < at_least:
        raise LogError(f"{log.path}: too little {c.KEY_TRUTH} ({len(rows)} messages)")
    return rows
