"""Write ROS 2 MCAP bags from already-serialized (CDR) messages, without rclpy.

The file uses the MCAP ``ros2`` profile, ``ros2msg`` schemas (see :mod:`.schemas`) and ``cdr``
message encoding, the layout ``ros2 bag record -s mcap`` writes, so ``ros2 bag play``, Foxglove
and PlotJuggler read it.

Crash safety: the file is written without a user-space buffer, so each chunk is handed to the
operating system as soon as it is finished. A writer killed with SIGKILL leaves a file without
summary whose complete chunks are all readable with :func:`rfgun_ros.bag.reader.read_raw_tolerant`.
Call :meth:`BagWriter.flush` to finish the chunk in progress early (e.g. once per second).
"""

from __future__ import annotations

import os
from typing import Dict, Optional

from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer

from rfgun_ros import __version__
from rfgun_ros.bag.schemas import message_definition, normalize_type_name
from rfgun_ros.errors import BagError, ConfigError

__all__ = ['BagWriter', 'LIBRARY', 'qos_profiles_yaml']

#: Library string written into the MCAP header.
LIBRARY = f'rfgun_ros {__version__} (mcap python writer)'

_COMPRESSION = {
    'zstd': CompressionType.ZSTD,
    'lz4': CompressionType.LZ4,
    'none': CompressionType.NONE,
    '': CompressionType.NONE,
    None: CompressionType.NONE,
}


def qos_profiles_yaml(reliability: str = 'reliable', durability: str = 'volatile',
                      history: str = 'keep_last', depth: int = 10) -> str:
    """``offered_qos_profiles`` text for one publisher, in rosbag2's (Jazzy, version 9) YAML
    layout: policies as strings, durations as ``{sec, nsec}`` (0, 0 = unspecified)."""
    allowed = {'reliability': ('reliable', 'best_effort', 'system_default'),
               'durability': ('volatile', 'transient_local', 'system_default'),
               'history': ('keep_last', 'keep_all', 'system_default')}
    for key, value in (('reliability', reliability), ('durability', durability),
                       ('history', history)):
        if value not in allowed[key]:
            raise ConfigError(f'{key} = {value!r}: expected one of {", ".join(allowed[key])}')
    if not isinstance(depth, int) or depth < 0:
        raise ConfigError(f'depth = {depth!r}: expected a message count >= 0')
    zero = '\n    sec: 0\n    nsec: 0'
    return (f'- history: {history}\n  depth: {depth}\n  reliability: {reliability}\n'
            f'  durability: {durability}\n  deadline:{zero}\n  lifespan:{zero}\n'
            f'  liveliness: automatic\n  liveliness_lease_duration:{zero}\n'
            f'  avoid_ros_namespace_conventions: false\n')


class _DirectSink:
    """Minimal write/tell/flush stream over an unbuffered file: every write reaches the OS."""

    def __init__(self, raw) -> None:
        self._raw = raw

    def write(self, data) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            n = self._raw.write(view)
            if n is None:  # pragma: no cover - only for non-blocking raw files
                continue
            view = view[n:]
        return total

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._raw.close()


class BagWriter:
    """An MCAP bag being written. Use as a context manager or call :meth:`close`.

    :param path: file to create (its directory must exist and be writable).
    :param chunk_size: uncompressed bytes per chunk before the chunk is finished and written.
    :param compression: ``'zstd'``, ``'lz4'`` or ``'none'``.
    :param overwrite: replace an existing file instead of refusing.
    :raises BagError: the file exists (and ``overwrite`` is false) or cannot be created.
    """

    def __init__(self, path, *, chunk_size: int = 1 << 20, compression: Optional[str] = 'zstd',
                 overwrite: bool = False) -> None:
        self.path = os.fspath(path)
        if compression not in _COMPRESSION:
            raise ConfigError(f"compression = {compression!r}: expected 'zstd', 'lz4' or 'none'")
        if not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ConfigError(f'chunk_size = {chunk_size!r}: expected a positive size in bytes')
        self.compression = compression or 'none'
        self.counts: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._types: Dict[str, str] = {}
        self._schemas: Dict[str, int] = {}
        self._closed = False

        directory = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(directory):
            raise BagError(f'cannot write bag {self.path}: directory {directory} does not exist')
        if os.path.isdir(self.path):
            raise BagError(f'cannot write bag {self.path}: it is a directory')
        if not overwrite and os.path.lexists(self.path):
            raise BagError(f'refusing to overwrite existing bag {self.path} '
                           '(pass overwrite=True or choose another path)')
        if not os.access(directory, os.W_OK | os.X_OK):
            raise BagError(f'cannot write bag {self.path}: directory {directory} is not writable')
        try:
            raw = open(self.path, 'wb' if overwrite else 'xb', buffering=0)
        except FileExistsError as exc:
            raise BagError(f'refusing to overwrite existing bag {self.path}') from exc
        except OSError as exc:
            raise BagError(f'cannot write bag {self.path}: {exc.strerror or exc}') from exc
        self._sink = _DirectSink(raw)
        try:
            self._writer = Writer(self._sink, chunk_size=chunk_size,
                                  compression=_COMPRESSION[compression])
            self._writer.start(profile=Profile.ROS2, library=LIBRARY)
        except Exception as exc:
            self._sink.close()
            raise BagError(f'cannot start bag {self.path}: {exc}') from exc

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    # -- topics and messages ---------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, qos_profiles_yaml: str = '', *,
                  definition: Optional[str] = None) -> int:
        """Register a topic and return its MCAP channel id.

        ``type_name`` is ``pkg/msg/Name`` or ``pkg/Name`` (stored as ``pkg/msg/Name``).
        ``qos_profiles_yaml`` goes into the channel metadata ``offered_qos_profiles`` as rosbag2
        writes it (a YAML list of QoS profiles; empty means unknown). ``definition`` overrides
        the schema text looked up with :func:`message_definition` (e.g. when copying a bag).
        Registering the same topic again with the same type returns the same id.
        """
        self._check_open()
        pkg, name = normalize_type_name(type_name)
        full = f'{pkg}/msg/{name}'
        if topic in self._channels:
            if self._types[topic] != full:
                raise BagError(f'topic {topic} is already registered with type '
                               f'{self._types[topic]}, not {full}')
            return self._channels[topic]
        if not isinstance(topic, str) or not topic:
            raise BagError(f'invalid topic name {topic!r}')
        schema_id = self._schemas.get(full)
        if schema_id is None:
            text = definition if definition is not None else message_definition(full)
            schema_id = self._writer.register_schema(
                name=full, encoding=SchemaEncoding.ROS2, data=text.encode('utf-8'))
            self._schemas[full] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.CDR, schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_profiles_yaml or ''})
        self._channels[topic] = channel_id
        self._types[topic] = full
        self.counts[topic] = 0
        return channel_id

    def write_raw(self, topic: str, data: bytes, log_time_ns: int,
                  publish_time_ns: Optional[int] = None) -> None:
        """Append one CDR-serialized message (bytes as from ``rclpy.serialization``)."""
        self._check_open()
        channel_id = self._channels.get(topic)
        if channel_id is None:
            raise BagError(f'topic {topic} was not registered with add_topic() '
                           f'in bag {self.path}')
        log_time_ns = int(log_time_ns)
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish < 0:
            raise BagError(f'negative time stamp for a message on {topic}')
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=bytes(data),
                                 publish_time=publish, sequence=self.counts[topic] & 0xFFFFFFFF)
        self.counts[topic] += 1

    def flush(self) -> None:
        """Finish the chunk in progress (if it holds messages) and hand it to the OS."""
        self._check_open()
        self._writer.flush()

    @property
    def message_count(self) -> int:
        """Messages written so far on all topics."""
        return sum(self.counts.values())

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the
        footer, and close the file. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        except OSError as exc:
            raise BagError(f'cannot finish bag {self.path}: {exc}') from exc
        finally:
            self._sink.close()

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is already closed')

    def __repr__(self) -> str:
        state = 'closed' if self._closed else 'open'
        return f'BagWriter({self.path!r}, {state}, {self.message_count} messages)'
