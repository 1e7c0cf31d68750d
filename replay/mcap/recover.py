"""``npc recover IN OUT``: rewrite a damaged MCAP recording into a valid one.

The input is walked record by record (``replay.mcap.records.scan`` with ``resync``): every
chunk that decompresses and passes its CRC is kept, loose messages too; after a broken
record frame the scan searches forward for the next intact chunk. The output gets the
same schemas, channels (ids and topics), attachments and metadata, the salvaged
messages in their original order, a fresh summary and indexes, and an ``npc.recovered``
metadata record saying what was lost. The python ``mcap`` library has no recovery.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gateway.errors import RecordingError
from replay.mcap.reader import McapRecording
from replay.mcap.records import McapFileWriter

RECOVERED_METADATA = "npc.recovered"


@dataclass(slots=True)
class RecoverReport:
    messages: int = 0
    chunks_lost: int = 0
    bytes_skipped: int = 0
    was_complete: bool = False
    damage: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [
            f"messages recovered: {self.messages}",
            f"chunks lost:        {self.chunks_lost}",
            f"bytes skipped:      {self.bytes_skipped}",
            f"input complete:     {'yes' if self.was_complete else 'no (no footer)'}",
        ]
        out += [f"damage: {d}" for d in self.damage]
        return out


def recover(src: Path | str, dst: Path | str) -> RecoverReport:
    """Write the intact content of ``src`` to ``dst`` as a valid MCAP file."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError("recover needs a different output file than its input")
    with McapRecording(src) as rec:
        # pass 1: definitions and damage (resynchronising after broken records)
        for _ in rec.raw_messages(strict=False, resync=True):
            pass
        result = rec.scan_result
        if result.size and not result.header_library and not result.channels:
            first = result.damage[0] if result.damage else "no MCAP records"
            raise RecordingError(f"{src}: nothing to recover: {first}")
        report = RecoverReport(
            chunks_lost=result.chunks_lost,
            bytes_skipped=result.bytes_skipped,
            was_complete=result.complete,
            damage=[str(d) for d in result.damage],
        )
        schemas = dict(result.schemas)
        channels = dict(result.channels)
        attachments = list(result.attachments)
        metadata = list(result.metadata)
        profile, library = result.header_profile, result.header_library
        try:
            stream = dst.open("wb")
        except OSError as exc:
            raise RecordingError(f"cannot write {dst}: {exc.strerror or exc}") from exc
        with stream:
            out = McapFileWriter(stream, profile=profile, library=library or "npc-gateway")
            for s in schemas.values():
                out.add_schema(s.id, s.name, s.encoding, s.data)
            for c in channels.values():
                out.add_channel(
                    c.id,
                    c.topic,
                    c.message_encoding,
                    c.schema_id if c.schema_id in schemas else 0,
                    c.metadata,
                )
            for a in attachments:
                out.add_attachment(a.name, a.media_type, a.data, a.log_time, a.create_time)
            for m in metadata:
                out.add_metadata(m.name, m.values)
            # pass 2: the messages, in file order
            for channel, log_time, data in rec.raw_messages(strict=False, resync=True):
                out.add_message(channel.id, log_time, data)
                report.messages += 1
            out.add_metadata(
                RECOVERED_METADATA,
                {
                    "source": src.name,
                    "messages": str(report.messages),
                    "chunks_lost": str(report.chunks_lost),
                    "bytes_skipped": str(report.bytes_skipped),
                    "source_complete": str(report.was_complete).lower(),
                    "damage": "; ".join(report.damage)[:4000],
                },
            )
            out.finish()
    return report
