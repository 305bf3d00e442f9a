"""Read ROS 2 MCAP bags without rclpy (``mcap`` + ``mcap-ros2-support`` only).

* :func:`read_messages` decodes messages into dynamic objects (fields as attributes).
* :func:`read_raw` yields the CDR bytes (e.g. to republish with rclpy, or to copy).
* :func:`bag_info` summarises a bag (from its summary section, or by a full scan).
* :func:`read_raw_tolerant` reads a bag whose writer was killed (no summary/footer): it yields
  every message of every complete chunk and stops quietly at the truncated tail.
"""

from __future__ import annotations

import io
import logging
import os
import struct
import zlib
from typing import Dict, Iterable, Iterator, Optional, Tuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from rfgun_ros.errors import BagError

__all__ = ['read_messages', 'read_raw', 'bag_info', 'read_raw_tolerant']

_log = logging.getLogger(__name__)

_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])

RawRecord = Tuple[str, str, int, int, bytes]


def _open(path):
    path = os.fspath(path)
    try:
        return open(path, 'rb')
    except FileNotFoundError as exc:
        raise BagError(f'bag {path} does not exist') from exc
    except OSError as exc:
        raise BagError(f'cannot open bag {path}: {exc.strerror or exc}') from exc


def _topic_filter(topics) -> Optional[set]:
    if topics is None:
        return None
    if isinstance(topics, str):
        return {topics}
    return set(topics)


def _indexed_reader(f, path, decoder_factories=()):
    """A seeking reader of a complete bag, or BagError (pointing at read_raw_tolerant)."""
    hint = '(if the recorder was killed, read it with read_raw_tolerant())'
    if not _has_tail_magic(f):
        raise BagError(f'bag {path} is incomplete (no MCAP footer) {hint}')
    try:
        reader = make_reader(f, decoder_factories=decoder_factories)
        reader.get_summary()
    except (McapError, struct.error, ValueError, EOFError) as exc:
        raise BagError(f'cannot read bag {path}: {exc} {hint}') from exc
    return reader


def read_messages(path, topics: Optional[Iterable[str]] = None
                  ) -> Iterator[Tuple[str, str, int, object]]:
    """Yield ``(topic, type_name, log_time_ns, decoded_msg)`` in log-time order.

    ``type_name`` is the schema name (``pkg/msg/Name``); ``decoded_msg`` is a dynamic object
    from mcap_ros2 whose fields are attributes (``msg.header.stamp.sec``, ``msg.temperature``).
    """
    wanted = _topic_filter(topics)
    with _open(path) as f:
        reader = _indexed_reader(f, path, decoder_factories=[DecoderFactory()])
        try:
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=True):
                yield channel.topic, schema.name if schema else '', message.log_time, decoded
        except (McapError, struct.error, zlib.error) as exc:
            raise BagError(f'cannot decode bag {path}: {exc}') from exc


def read_raw(path, topics: Optional[Iterable[str]] = None) -> Iterator[RawRecord]:
    """Yield ``(topic, type_name, log_time_ns, publish_time_ns, cdr_bytes)`` in log-time order."""
    wanted = _topic_filter(topics)
    with _open(path) as f:
        reader = _indexed_reader(f, path)
        try:
            for schema, channel, message in reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=True):
                yield (channel.topic, schema.name if schema else '', message.log_time,
                       message.publish_time, message.data)
        except (McapError, struct.error, zlib.error) as exc:
            raise BagError(f'cannot read bag {path}: {exc}') from exc


def _chunk_records(body: bytes):
    """(compression, records) of one complete chunk; raises on corruption (CRC checked)."""
    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    if len(chunk.data) != struct.unpack_from('<Q', body, 32 + len(chunk.compression))[0]:
        raise McapError('chunk data shorter than its declared length')
    return chunk.compression or 'none', breakup_chunk(chunk, validate_crc=True)


def _has_tail_magic(f) -> bool:
    """True when the file ends with the MCAP magic (i.e. the writer finished it)."""
    try:
        f.seek(-len(_MAGIC), io.SEEK_END)
    except OSError:
        return False
    ok = f.read(len(_MAGIC)) == _MAGIC
    f.seek(0)
    return ok


def _scan(path, topics=None, stats: Optional[dict] = None) -> Iterator[RawRecord]:
    """Linear scan of the data section, tolerant of a truncated or corrupt tail."""
    wanted = _topic_filter(topics)
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    if stats is None:
        stats = {}
    stats.update(chunks=0, compression=set(), truncated=False, header=None,
                 schemas=schemas, channels=channels)

    def emit(record) -> Iterator[RawRecord]:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                _log.warning('%s: message on unknown channel %d skipped', path,
                             record.channel_id)
                return
            if wanted is not None and channel.topic not in wanted:
                return
            schema = schemas.get(channel.schema_id)
            yield (channel.topic, schema.name if schema else '', record.log_time,
                   record.publish_time, record.data)

    with _open(path) as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(8) != _MAGIC:
            raise BagError(f'{path} is not an MCAP file (bad magic)')
        pos = 8
        while True:
            head = f.read(9)
            if len(head) < 9:
                stats['truncated'] = True
                break
            opcode, length = struct.unpack('<BQ', head)
            if pos + 9 + length > size:
                stats['truncated'] = True
                break
            body = f.read(length)
            if len(body) < length:
                stats['truncated'] = True
                break
            pos += 9 + length
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                break  # end of the data section: the summary follows
            try:
                if opcode == Opcode.CHUNK:
                    compression, records = _chunk_records(body)
                    stats['chunks'] += 1
                    stats['compression'].add(compression)
                elif opcode == Opcode.SCHEMA:
                    records = [Schema.read(ReadDataStream(io.BytesIO(body)))]
                elif opcode == Opcode.CHANNEL:
                    records = [Channel.read(ReadDataStream(io.BytesIO(body)))]
                elif opcode == Opcode.MESSAGE:
                    records = [Message.read(ReadDataStream(io.BytesIO(body)), length)]
                elif opcode == Opcode.HEADER:
                    stats['header'] = Header.read(ReadDataStream(io.BytesIO(body)))
                    records = []
                else:
                    records = []  # indexes, attachments, metadata: not needed here
            except Exception as exc:  # corrupt record: stop at the last good one
                _log.warning('%s: stopping at corrupt record (opcode %d) at byte %d: %s',
                             path, opcode, pos - 9 - length, exc)
                stats['truncated'] = True
                break
            for record in records:
                yield from emit(record)
    if stats['truncated']:
        _log.info('%s: bag has no complete summary; read %d complete chunks',
                  path, stats['chunks'])


def read_raw_tolerant(path, topics: Optional[Iterable[str]] = None) -> Iterator[RawRecord]:
    """Yield ``(topic, type_name, log_time_ns, publish_time_ns, cdr_bytes)`` in file order from
    any MCAP file, complete or not.

    Every message of every complete chunk is yielded; a chunk cut off by a crash (or failing its
    CRC) and everything after it is skipped. The summary and footer are not needed.
    """
    yield from _scan(path, topics)


def bag_info(path) -> dict:
    """Summary of a bag.

    Returns a dict with ``path``, ``size_bytes``, ``topics`` (``{topic: {'type', 'count',
    'message_encoding', 'offered_qos_profiles'}}``), ``message_count``, ``start_time_ns``,
    ``end_time_ns`` (None when empty), ``duration_ns``, ``duration_s``, ``chunk_count``,
    ``compression`` (``'zstd'``, ``'lz4'``, ``'none'``, ``'mixed'`` or None without chunks),
    ``profile``, ``library`` and ``complete`` (True when read from a summary section; False
    when the bag had to be scanned, e.g. after a crash).
    """
    spath = os.fspath(path)
    try:
        size = os.path.getsize(spath)
    except OSError as exc:
        raise BagError(f'bag {spath} does not exist or cannot be read') from exc
    info = {'path': spath, 'size_bytes': size}
    summary = None
    header = None
    with _open(spath) as f:
        if _has_tail_magic(f):
            try:
                reader = make_reader(f)
                header = reader.get_header()
                summary = reader.get_summary()
            except Exception:  # damaged summary: fall back to a scan
                summary = None
    if summary is not None and summary.statistics is not None:
        st = summary.statistics
        topics = {}
        for cid, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            topics[ch.topic] = {
                'type': schema.name if schema else '',
                'count': int(st.channel_message_counts.get(cid, 0)),
                'message_encoding': ch.message_encoding,
                'offered_qos_profiles': ch.metadata.get('offered_qos_profiles', ''),
            }
        total = int(st.message_count)
        start = int(st.message_start_time) if total else None
        end = int(st.message_end_time) if total else None
        comps = {ci.compression or 'none' for ci in summary.chunk_indexes}
        chunk_count = int(st.chunk_count)
        complete = True
    else:
        stats: dict = {}
        topics = {}
        total = 0
        start = end = None
        for topic, type_name, log_time, _pub, _data in _scan(spath, stats=stats):
            entry = topics.setdefault(topic, {'type': type_name, 'count': 0,
                                              'message_encoding': 'cdr',
                                              'offered_qos_profiles': ''})
            entry['count'] += 1
            total += 1
            start = log_time if start is None else min(start, log_time)
            end = log_time if end is None else max(end, log_time)
        for ch in stats['channels'].values():  # topics registered but without messages
            if ch.topic not in topics:
                schema = stats['schemas'].get(ch.schema_id)
                topics[ch.topic] = {'type': schema.name if schema else '', 'count': 0,
                                    'message_encoding': ch.message_encoding,
                                    'offered_qos_profiles': ''}
            topics[ch.topic]['message_encoding'] = ch.message_encoding
            topics[ch.topic]['offered_qos_profiles'] = ch.metadata.get(
                'offered_qos_profiles', '')
        comps = stats['compression']
        chunk_count = stats['chunks']
        header = header or stats['header']
        complete = False
    if not comps:
        compression = None
    elif len(comps) == 1:
        compression = next(iter(comps))
    else:
        compression = 'mixed'
    duration = (end - start) if total else 0
    info.update(
        topics=topics, message_count=total, start_time_ns=start, end_time_ns=end,
        duration_ns=duration, duration_s=duration * 1e-9, chunk_count=chunk_count,
        compression=compression,
        profile=header.profile if header else None,
        library=header.library if header else None,
        complete=complete,
    )
    return info
