"""MCAP files of a run: one channel per bus key, raw msgpack as it was on the bus, plus
JSON views that Foxglove plots.  Pure: no Zenoh here (the recorder service feeds it).

Layout of a recording
---------------------
- topic = the key relative to ``sensorimotor/<robot>/`` (``robot/state``,
  ``sensors/camera/features``, ``alive/camera``, ``sim/jacobian``, ...);
  message encoding ``msgpack`` with a ``jsonschema`` schema where the key's message kind
  is known (:func:`sensorimotor.messages.json_schema`), the schema-less ``msgpack``
  elsewhere (replies to queries, which the recorder samples);
- topic ``view/<...>``: the JSON view of the main streams (:mod:`.views`), encoding
  ``json`` with a ``jsonschema`` schema;
- log_time = when the recorder received it (ns, wall clock), publish_time = the message's
  sim time ``t`` in ns where it has one (else log_time);
- metadata ``sensorimotor``: robot, key prefix, recorder version, start (wall, ISO).

Durability: the file is written unbuffered and each chunk is closed at least every
``flush_every`` seconds, so a recorder killed mid-run (SIGKILL, power) leaves a file
readable up to its last complete chunk (:func:`read` tolerates the torn end).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

PROFILE = "sensorimotor"
#: Message encodings of the channels.
MSGPACK, JSON = "msgpack", "json"


@dataclass
class Rotation:
    """When a recording moves on to its next file: ``max_bytes`` written, or
    ``max_seconds`` since the file was opened (0: never)."""

    max_bytes: int = 0
    max_seconds: float = 0.0

    def __post_init__(self):
        if self.max_bytes < 0 or self.max_seconds < 0:
            raise ValueError(
                f"rotation: expected max_bytes and max_seconds >= 0, got "
                f"{self.max_bytes!r}, {self.max_seconds!r}"
            )

    @property
    def rotates(self) -> bool:
        return bool(self.max_bytes or self.max_seconds)


def part_path(path: Path, index: int) -> Path:
    """File ``index`` of a recording at ``path``: the path itself first, then
    ``<stem>_0001.mcap``, ``<stem>_0002.mcap``... beside it (a rotation or a split; sorted
    by name = in order)."""
    if index == 0:
        return path
    return path.with_name(f"{path.stem}_{index:04d}{path.suffix or '.mcap'}")


class _Direct:
    """A file whose every write reaches the OS at once: a SIGKILL loses at most the open
    chunk, never a written one that a Python buffer still held.  (The mcap Writer wraps
    a raw file in a BufferedWriter of its own, and does not flush it on finish; this is
    neither, so it is used as it is.)"""

    def __init__(self, path: Path):
        # "x": created here, or FileExistsError (a recording never overwrites a file)
        self._f = open(path, "xb", buffering=0)

    def write(self, data) -> int:
        view = memoryview(data)
        while view:  # a raw write may be partial
            view = view[self._f.write(view) :]
        return len(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._f.close()


class McapSink:
    """Writes a recording: :meth:`write` each (topic, payload); rotates, splits, closes.

    Parameters
    ----------
    path : Path
        The recording (rotated parts are named after it: :func:`part_path`).
    metadata : dict
        Written as the ``sensorimotor`` metadata record of every part.
    schemas : callable
        topic → (schema name, schema JSON text) or None: the schema of a topic's channel.
    rotation : Rotation
    chunk_size : int
        Bytes of messages per chunk (compressed with zstd).
    flush_every : float
        Seconds after which an open chunk is closed and written even if not full.
    clock : callable
        Wall seconds (for rotation by time and flushes).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict[str, str],
        schemas,
        rotation: Rotation | None = None,
        chunk_size: int = 256 * 1024,
        flush_every: float = 1.0,
        clock=time.time,
    ):
        self.path = Path(path)
        self.metadata = {k: str(v) for k, v in metadata.items()}
        self.schemas = schemas
        self.rotation = rotation or Rotation()
        self.chunk_size, self.flush_every, self.clock = int(chunk_size), flush_every, clock
        self.files: list[str] = []
        self.messages = 0
        self.bytes_in = 0  # payload bytes written, all parts
        self._index = 0
        self._open()

    # ------------------------------------------------------------------ files
    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:  # never over a file that exists: the next free part instead
            p = part_path(self.path, self._index)
            try:
                self._file = _Direct(p)
                break
            except FileExistsError:
                self._index += 1
        self._writer = Writer(
            self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD
        )
        self._writer.start(profile=PROFILE, library="sensorimotor")
        self._writer.add_metadata(PROFILE, {**self.metadata, "part": str(self._index)})
        self._channels: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._opened = self._flushed = self.clock()
        self.files.append(str(p))

    def _close(self) -> None:
        self._writer.finish()
        self._file.close()

    def _channel(self, topic: str, encoding: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            schema_id = 0
            found = self.schemas(topic)
            if found is not None:
                name, text = found
                schema_id = self._schema_ids.get(name, 0)
                if not schema_id:
                    schema_id = self._writer.register_schema(name, "jsonschema", text.encode())
                    self._schema_ids[name] = schema_id
            ch = self._writer.register_channel(topic, encoding, schema_id)
            self._channels[topic] = ch
        return ch

    @property
    def current(self) -> str:
        return self.files[-1]

    def size(self) -> int:
        """Bytes of the current part on disk (the open chunk not yet included)."""
        return self._file.tell()

    # ----------------------------------------------------------------- writes
    def write(
        self, topic: str, payload: bytes, encoding: str, log_ns: int, publish_ns: int | None = None
    ) -> None:
        ch = self._channel(topic, encoding)
        self._writer.add_message(
            ch,
            log_time=int(log_ns),
            data=payload,
            publish_time=int(log_ns if publish_ns is None else publish_ns),
            sequence=self.messages & 0xFFFFFFFF,
        )
        self.messages += 1
        self.bytes_in += len(payload)

    def tick(self) -> bool:
        """Time-driven work, called often: close an open chunk every ``flush_every`` s,
        rotate by size or time.  Returns whether a new part was opened."""
        now = self.clock()
        if now - self._flushed >= self.flush_every:
            self._writer.flush()  # closes and writes the open chunk (no fsync)
            self._flushed = now
        r = self.rotation
        if (r.max_bytes and self.size() >= r.max_bytes) or (
            r.max_seconds and now - self._opened >= r.max_seconds
        ):
            self.split()
            return True
        return False

    def split(self) -> str:
        """Close this part and open the next; returns the new part's path."""
        self._close()
        self._index += 1
        self._open()
        return self.current

    def close(self) -> None:
        self._close()


# --------------------------------------------------------------------- reading
@dataclass
class Record:
    """One message of a recording."""

    topic: str
    encoding: str
    log_ns: int
    publish_ns: int
    data: bytes


@dataclass
class Contents:
    """What :func:`read` found: the messages (log-time order), the metadata, and
    whether the file ended torn (a recorder killed mid-write) and where."""

    records: list[Record] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    schemas: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic → schema
    truncated: str | None = None  # why reading stopped early, None for a whole file

    def topics(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.records:
            out[r.topic] = out.get(r.topic, 0) + 1
        return out


def read(path: str | Path) -> Contents:
    """Every message of one MCAP file, in log-time order, reading the records as they
    come (not the summary at the end): a file cut short by a kill is read up to its last
    complete chunk, and ``truncated`` says why it stopped."""
    out = Contents()
    from mcap.records import Channel, Message, Metadata, Schema

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            for rec in reader._stream_reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    if rec.schema_id in schemas:
                        try:
                            out.schemas[rec.topic] = json.loads(schemas[rec.schema_id].data)
                        except ValueError:
                            pass
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise McapError(f"message on unknown channel {rec.channel_id}")
                    out.records.append(
                        Record(
                            ch.topic, ch.message_encoding, rec.log_time, rec.publish_time, rec.data
                        )
                    )
                elif isinstance(rec, Metadata) and rec.name == PROFILE:
                    out.metadata.update(rec.metadata)
        except (McapError, EOFError, ValueError, OSError) as exc:
            out.truncated = f"{type(exc).__name__}: {exc}"[:300]
        except Exception as exc:  # mcap raises its own EndOfFile (not an EOFError) on a torn end
            if type(exc).__name__ != "EndOfFile":
                raise
            out.truncated = "EndOfFile: the file ends inside a record (cut short)"
    out.records.sort(key=lambda r: r.log_ns)  # (stable: equal times keep file order)
    return out


def read_all(paths: list[str | Path]) -> Contents:
    """Several parts of one recording (rotated or split), as one."""
    whole = Contents()
    for p in paths:
        c = read(p)
        whole.records.extend(c.records)
        whole.metadata = whole.metadata or c.metadata
        whole.schemas.update(c.schemas)
        if c.truncated:
            whole.truncated = f"{p}: {c.truncated}"
    whole.records.sort(key=lambda r: r.log_ns)
    return whole


def parts_of(path: str | Path) -> list[Path]:
    """The files of the recording at ``path``: the file itself, then ``<stem>_NNNN``
    parts beside it (a split or a rotation); ValueError if there is none."""
    p = Path(path)
    parts = ([p] if p.is_file() else []) + sorted(p.parent.glob(f"{p.stem}_[0-9][0-9][0-9][0-9]*"))
    if not parts:
        raise ValueError(f"recording: no file {p} (nor parts {p.stem}_NNNN{p.suffix})")
    return parts


def info(path: str | Path) -> dict[str, Any]:
    """What ``mcap info`` shows: size, duration, messages per channel, whether it is torn."""
    c = read(path)
    times = [r.log_ns for r in c.records]
    return {
        "path": str(path),
        "bytes": os.path.getsize(path),
        "messages": len(c.records),
        "start_ns": min(times) if times else None,
        "end_ns": max(times) if times else None,
        "duration": (max(times) - min(times)) / 1e9 if times else 0.0,
        "channels": c.topics(),
        "metadata": c.metadata,
        "truncated": c.truncated,
    }
