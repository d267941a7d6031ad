"""Finishing an MCAP file whose writer was killed hard (like ``mcap recover``)."""

from __future__ import annotations

from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from mmteleop.errors import InvalidInputError


def recover(path: str | Path, out: str | Path) -> dict[str, int]:
    """Copy every complete message of an unfinished MCAP file into a finished one.

    A writer killed hard (SIGKILL, power loss) leaves its header, schemas, channels and
    the chunks completed so far, but no summary or footer; readers that seek to the
    footer refuse such a file. This streams its records until the truncated tail and
    writes them again with a proper end. Works on finished files too (a plain copy).

    Args:
        path: The unfinished file.
        out: The file to write (must differ from ``path``).

    Returns:
        Messages recovered per topic.

    Raises:
        InvalidInputError: ``out`` is ``path``.
    """
    src, dst = Path(path), Path(out)
    if src.resolve() == dst.resolve():
        raise InvalidInputError("out", "a file other than the one recovered", f"'{dst}'")
    counts: dict[str, int] = {}
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="mmteleop mcap_log recover")
        schemas: dict[int, int] = {}
        channels: dict[int, tuple[int, str]] = {}
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                # A finished file repeats schemas and channels in its summary: once each.
                if isinstance(rec, Schema) and rec.id not in schemas:
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channels:
                    cid = w.register_channel(
                        rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), rec.metadata
                    )
                    channels[rec.id] = (cid, rec.topic)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    cid, topic = channels[rec.channel_id]
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    counts[topic] = counts.get(topic, 0) + 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
        except McapError:
            pass  # the truncated tail: a record cut off by the kill
        w.finish()
    return counts
