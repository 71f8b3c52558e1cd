"""Streaming access to one MCAP file: channels, counts, windowed message iteration.

Indexed files are read through the summary and chunk index (``mcap``'s
SeekingReader: time windows seek, only the chunks holding the wanted topics are
decompressed). Files without a usable summary (truncated recordings, unchunked
files) are read linearly record by record in file order — never sorted in
memory — and reading stops at the first broken record with a warning naming
its byte offset.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, DataEnd, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from mvhmr_logs.errors import InputError
from mvhmr_logs.ingest.messages import decoder_factories

MAGIC = b"\x89MCAP0\r\n"


@dataclass
class ChannelInfo:
    channel: Channel
    schema: Schema | None
    message_count: int | None = None  # None when the file has no statistics

    @property
    def topic(self) -> str:
        return self.channel.topic

    @property
    def schema_name(self) -> str:
        return self.schema.name if self.schema is not None else ""


@dataclass
class McapSource:
    """One opened MCAP file (the file handle is opened per iteration, so this is cheap to keep)."""

    path: Path
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    indexed: bool = False
    truncated_at: int | None = None
    broken: str = ""  # why the linear reader stopped at ``truncated_at`` when it is not a plain cut
    summary_damaged_at: int | None = None  # linear read: the data section ended whole, the summary did not
    _stated: Statistics | None = None  # linear read: the Statistics record of the summary, when readable
    warnings: list[str] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    _factories: list[Any] = field(default_factory=decoder_factories)
    _decoders: dict[int, Callable[[bytes], Any]] = field(default_factory=dict)
    _summary: Summary | None = None
    _firsts: dict[str, Message] = field(default_factory=dict)

    # -- opening -----------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | Path) -> McapSource:
        path = Path(path)
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if not path.is_file():
            raise InputError(f"{path}: not a file")
        try:
            with open(path, "rb") as f:
                head = f.read(len(MAGIC))
        except OSError as error:
            raise InputError(f"{path}: cannot be read ({error.strerror or error})") from None
        if head != MAGIC:
            raise InputError(f"{path}: not an MCAP file (the first 8 bytes are not the MCAP magic)")
        src = cls(path=path)
        summary = None
        try:
            with open(path, "rb") as f:
                reader = SeekingReader(f)
                summary = reader.get_summary()
                if summary is not None and summary.chunk_indexes:
                    src.metadata = list(reader.iter_metadata())
        except Exception:  # noqa: BLE001 - a damaged summary (any library error): read the file linearly
            summary = None
        if summary is not None and summary.chunk_indexes:
            src.indexed = True
            src._summary = summary
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id) if ch.schema_id else None
                src.channels[cid] = ChannelInfo(ch, schema, counts.get(cid) if summary.statistics else None)
            if summary.statistics and summary.statistics.message_count:
                src.start_ns = summary.statistics.message_start_time
                src.end_ns = summary.statistics.message_end_time
            else:
                src.start_ns = min((c.message_start_time for c in summary.chunk_indexes), default=None)
                src.end_ns = max((c.message_end_time for c in summary.chunk_indexes), default=None)
        else:
            src._scan_linear()
        return src

    def _scan_linear(self) -> None:
        """One pass over a file without a usable index: channels, counts, time range, metadata."""
        counts: dict[int, int] = {}
        for record in self._linear_records():
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                t = record.log_time
                self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
                self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
            elif isinstance(record, Metadata):
                self.metadata.append(record)
            elif isinstance(record, Statistics):
                self._stated = record
        for cid, info in self.channels.items():
            info.message_count = counts.get(cid, 0)
        read, stated = sum(counts.values()), self._stated.message_count if self._stated else None
        if stated is not None and read < stated:
            self.warnings.append(
                f"{self.path}: {stated - read} of the {stated} messages its statistics count are missing "
                f"(a chunk removed or damaged); the frame sets there are left out")
        if self.summary_damaged_at is not None:
            self.warnings.append(
                f"{self.path}: its summary section is damaged at byte {self.summary_damaged_at} (index not "
                f"usable); the data section is whole and was read linearly ({read} messages)")
        if self.truncated_at is not None and self.broken:
            self.warnings.append(
                f"{self.path}: corrupt chunk or record at byte {self.truncated_at} ({self.broken}); "
                f"read the {sum(counts.values())} messages before it, the rest of the file is left out")
        elif self.truncated_at is not None:
            self.warnings.append(
                f"{self.path}: truncated MCAP (no summary; data ends in a broken record at byte offset "
                f"{self.truncated_at}); read the {sum(counts.values())} messages before it")
        elif not self.indexed:
            self.warnings.append(f"{self.path}: MCAP has no chunk index; reading it linearly")

    def _linear_records(self) -> Iterator[Any]:
        """Records in file order; registers channels; stops (recording the offset) at a broken record."""
        schemas: dict[int, Schema] = {}
        with open(self.path, "rb", buffering=1 << 20) as f:
            reader = StreamReader(f, skip_magic=False)
            records = reader.records
            offset = f.tell()
            data_ended = False
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except Exception as error:  # noqa: BLE001 - zstd/lz4/struct/record errors: the data ends
                    if isinstance(error, InvalidMagic) and offset > len(MAGIC):
                        return  # footer magic damaged after a complete data section: nothing lost
                    if data_ended:
                        self.summary_damaged_at = offset
                        return
                    self.truncated_at = offset
                    if not isinstance(error, (McapError, struct.error, EOFError)):
                        self.broken = f"{type(error).__name__}: {str(error)[:120]}"
                    return
                offset = f.tell()
                data_ended |= isinstance(record, DataEnd)
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.id not in self.channels:
                    self.channels[record.id] = ChannelInfo(record, schemas.get(record.schema_id))
                yield record

    # -- iteration ---------------------------------------------------------------------------
    def iter_messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                      end_ns: int | None = None) -> Iterator[tuple[ChannelInfo, Message]]:
        """Messages of ``topics`` with ``start_ns <= log_time < end_ns``.

        Indexed files: log-time order, seeking only chunks that overlap the window.
        Linear files: file order.
        """
        wanted = set(topics) if topics is not None else None
        if self.indexed:
            with open(self.path, "rb") as f:
                # chunk CRCs cost about what decompression does (~1 ms/MB), far below image decoding,
                # and turn silent corruption into an error naming the file
                reader = SeekingReader(f, validate_crcs=True)
                # SeekingReader caches the summary it reads; hand it the one read at open
                reader._summary = self._summary
                try:
                    for _, channel, message in reader.iter_messages(
                            topics=sorted(wanted) if wanted is not None else None,
                            starting_at=start_ns, ending_before=end_ns):
                        yield self.channels[channel.id], message
                except Exception as error:  # noqa: BLE001 - zstd/lz4/CRC/struct errors all mean corrupt data
                    where = self._first_broken_chunk()
                    at = f" at byte {where}" if where is not None else ""
                    raise InputError(f"{self.path}: corrupt chunk{at} ({type(error).__name__}: "
                                     f"{str(error)[:160]}); the file's data does not match its index"
                                     ) from None
            return
        for record in self._linear_records():
            if not isinstance(record, Message):
                continue
            info = self.channels.get(record.channel_id)
            if info is None:
                continue
            if wanted is not None and info.topic not in wanted:
                continue
            if start_ns is not None and record.log_time < start_ns:
                continue
            if end_ns is not None and record.log_time >= end_ns:
                continue
            yield info, record

    def _first_broken_chunk(self) -> int | None:
        """The byte offset of the first indexed chunk that does not read, decompress and pass its CRC
        (only asked once reading has failed, to name where)."""
        from mcap.reader import breakup_chunk
        from mcap.records import Chunk

        if self._summary is None:
            return None
        with open(self.path, "rb") as f:
            for index in sorted(self._summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                try:
                    f.seek(index.chunk_start_offset)
                    record = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
                    if not isinstance(record, Chunk):
                        return index.chunk_start_offset
                    breakup_chunk(record, validate_crc=True)
                except Exception:  # noqa: BLE001 - any failure is the broken chunk
                    return index.chunk_start_offset
        return None

    def first_message(self, topic: str) -> Message | None:
        if topic in self._firsts:
            return self._firsts[topic]
        for _, message in self.iter_messages([topic]):
            return message
        return None

    def prefetch_first_messages(self, topics: Iterable[str], horizon_ns: int = 2_000_000_000) -> None:
        """Read the first message of many topics in one sweep from the start (usually one chunk)
        instead of one seek per topic; topics that begin later than ``horizon_ns`` after the first
        message are left to :meth:`first_message`'s own seek."""
        wanted = {t for t in topics if t not in self._firsts}
        if not wanted:
            return
        first_t = None
        for info, message in self.iter_messages(wanted):
            first_t = message.log_time if first_t is None else first_t
            if message.log_time - first_t > horizon_ns:
                break
            if info.topic in wanted:
                self._firsts[info.topic] = message
                wanted.discard(info.topic)
                if not wanted:
                    break

    def decoder(self, info: ChannelInfo) -> Callable[[bytes], Any]:
        """The decode function for a channel (raises ValueError when there is none)."""
        cid = info.channel.id
        fn = self._decoders.get(cid)
        if fn is None:
            for factory in self._factories:
                fn = factory.decoder_for(info.channel.message_encoding, info.schema)
                if fn is not None:
                    break
            if fn is None:
                raise ValueError(f"no decoder for message encoding {info.channel.message_encoding!r}")
            self._decoders[cid] = fn
        return fn

