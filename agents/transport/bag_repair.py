"""Make a recording whose process was killed readable again: every message of its complete chunks.

rosbags' MCAP writer keeps the chunk it is filling (up to 1 MiB) in memory and writes the MCAP's
summary and the bag's ``metadata.yaml`` only when the bag is closed. A recorder killed by SIGKILL
or the out-of-memory killer therefore leaves an MCAP that ends mid-way and no metadata: neither
rosbags nor ``ros2 bag`` opens it. The chunks written before the kill are whole, though, and each
holds its messages in full: `repair_bag` reads the file's records in order with the `mcap`
package's stream reader (schemas, channels, and the messages inside every complete chunk) until
the data ends, and writes them again as a new, closed bag. What it loses is what the recorder had
not written yet — at most one chunk: measured on the demo's round bags (joint states at 500 Hz, tf,
progress, the 1 Hz preview cloud, the plans) 280 kB/s, so a 1 MiB chunk is about 4 s of a round
(docs/protocol.md, "Recording").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from agents.transport import messages as m
from agents.transport.errors import RecordingError


@dataclass
class RepairReport:
    """What a repair recovered: messages per topic, and why reading the damaged file stopped."""

    source: Path
    out: Path
    counts: dict[str, int] = field(default_factory=dict)
    stopped_at: str = ""  # the error that ended the damaged file ("" if it ended cleanly)

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _mcap_of(folder: Path) -> Path:
    files = sorted(folder.glob("*.mcap"))
    if len(files) != 1:
        raise RecordingError(f"{folder} must hold exactly one .mcap file (a rosbag2 folder), "
                             f"found {len(files)}")
    return files[0]


def repair_bag(path: str | Path, out: str | Path | None = None) -> RepairReport:
    """The messages of the complete chunks of the bag at ``path``, written as a closed bag at ``out``
    (default ``<path>-repaired``; the damaged bag is left as it is)."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    source = Path(path)
    if not source.is_dir():
        raise RecordingError(f"no bag folder at {source}")
    target = Path(out) if out is not None else source.with_name(source.name + "-repaired")
    if target.exists():
        raise RecordingError(f"{target} exists already; give another --out")
    report = RepairReport(source, target)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    connections: dict[int, object] = {}
    ts = m.typestore()
    writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        with _mcap_of(source).open("rb") as f:
            records = StreamReader(f, validate_crcs=True).records
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except Exception as e:  # the file ends inside a record: what follows was never written
                    report.stopped_at = f"{type(e).__name__}: {e}"
                    break
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if record.channel_id not in connections:
                        connections[record.channel_id] = _connection(writer, ts, channel,
                                                                     schemas[channel.schema_id].name, source)
                    writer.write(connections[record.channel_id], record.log_time, record.data)
                    report.counts[channel.topic] = report.counts.get(channel.topic, 0) + 1
    finally:
        writer.close()
    return report


def _connection(writer, ts, channel, msgtype: str, source: Path):
    if msgtype not in ts.types:
        raise RecordingError(f"{source}: topic {channel.topic} has the unknown type {msgtype}")
    return writer.add_connection(channel.topic, msgtype, typestore=ts)
