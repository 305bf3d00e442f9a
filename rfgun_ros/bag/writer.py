"""Write ROS 2 MCAP bags from already-serialized (CDR) messages, without rclpy.

The file uses the MCAP ``ros2`` profile, ``ros2msg`` schemas (see :mod:`.schemas`) and ``cdr``
message encoding, the layout ``ros2 bag record -s mcap`` writes, so ``ros2 bag play``, Foxglove
and PlotJuggler read it.

Crash safety: the file is written without a user-space buffer, so each chunk is handed to the
operating system as soon as it is finished. A writer killed with SIGKILL leaves a file without
summary whose complete chunks are all readable with :func:`rfgun_ros.bag.reader.read_raw_tolerant`.
Call :meth:`BagWriter.flush` to finish the chunk in progress early (e.g. once per second).

Write errors after the start (disk full ``ENOSPC``, file size limit ``EFBIG``, ``EIO``): the
failing call raises :class:`BagWriteError` (a :class:`BagError` naming the path and the OS error)
and the writer is *failed*: the file is cut back to the end of the last complete write (a record
boundary, so no torn record remains), nothing more is written to it, and every later write raises
BagWriteError. :meth:`BagWriter.close` then only closes the file (no summary: read it with
:func:`rfgun_ros.bag.reader.read_raw_tolerant`). :attr:`BagWriter.written_counts` says how many
messages per topic are in the file's complete chunks: exactly what the tolerant reader returns.
"""

from __future__ import annotations

import errno
import os
from typing import Dict, Optional

from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer

from rfgun_ros import __version__
from rfgun_ros.bag.schemas import message_definition, normalize_type_name
from rfgun_ros.errors import BagError, ConfigError

__all__ = ['BagWriteError', 'BagWriter', 'LIBRARY', 'qos_profiles_yaml']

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


class BagWriteError(BagError):
    """Writing to an open bag failed (disk full, file too large, I/O error). ``errno`` is the OS
    error's, the message names the bag and the OS error (``cannot write bag PATH: No space left on
    device (ENOSPC)``); ``path`` is the bag; ``cause`` the original OSError."""

    def __init__(self, path: str, cause: OSError) -> None:
        code = cause.errno
        name = errno.errorcode.get(code, str(code)) if code is not None else 'unknown'
        reason = cause.strerror or str(cause)
        super().__init__(code, f'cannot write bag {path}: {reason} ({name})')
        self.path = path
        self.cause = cause

    def __str__(self) -> str:
        return self.args[1]


class _DirectSink:
    """Minimal write/tell/flush stream over an unbuffered file: every write reaches the OS.

    ``good`` is the file offset after the last write call that completed; each call of
    :meth:`write` is one or more complete MCAP records (the mcap writer hands over whole
    records), so ``good`` is always a record boundary. On the first OSError the sink cuts the
    file back to ``good`` (a partial write leaves no torn record) and refuses further writes.
    """

    def __init__(self, raw) -> None:
        self._raw = raw
        self.good = 0
        self.error: Optional[OSError] = None

    def write(self, data) -> int:
        if self.error is not None:
            raise self.error
        view = memoryview(data)
        total = len(view)
        try:
            while view:
                n = self._raw.write(view)
                if n is None:  # pragma: no cover - only for non-blocking raw files
                    continue
                view = view[n:]
        except OSError as exc:
            self.error = exc
            self._cut_back()
            raise
        self.good += total
        return total

    def _cut_back(self) -> None:
        """Drop a partially written record at the end (best effort: the file may be gone)."""
        try:
            os.ftruncate(self._raw.fileno(), self.good)
            self._raw.seek(self.good)
        except OSError:
            pass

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
        self._pending: Dict[str, int] = {}   # per topic: messages in the chunk in progress
        self.error: Optional[BagWriteError] = None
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
        self._check_writable()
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
        text = None
        if schema_id is None:
            text = definition if definition is not None else message_definition(full)
        good = self._sink.good
        try:
            # (a schema or channel can fill the chunk in progress, which is then written)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=full, encoding=SchemaEncoding.ROS2, data=text.encode('utf-8'))
                self._schemas[full] = schema_id
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.CDR, schema_id=schema_id,
                metadata={'offered_qos_profiles': qos_profiles_yaml or ''})
        except OSError as exc:
            raise self._fail(exc, good) from exc
        self._after_io(good)
        self._channels[topic] = channel_id
        self._types[topic] = full
        self.counts[topic] = 0
        self._pending[topic] = 0
        return channel_id

    def write_raw(self, topic: str, data: bytes, log_time_ns: int,
                  publish_time_ns: Optional[int] = None) -> None:
        """Append one CDR-serialized message (bytes as from ``rclpy.serialization``).

        :raises BagWriteError: the file could not be written (the writer is failed from then on).
        """
        self._check_writable()
        channel_id = self._channels.get(topic)
        if channel_id is None:
            raise BagError(f'topic {topic} was not registered with add_topic() '
                           f'in bag {self.path}')
        log_time_ns = int(log_time_ns)
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish < 0:
            raise BagError(f'negative time stamp for a message on {topic}')
        payload = bytes(data)
        sequence = self.counts[topic] & 0xFFFFFFFF
        good = self._sink.good
        # counted before the call: the message is in the chunk in progress even if writing the
        # chunk it completes fails
        self.counts[topic] += 1
        self._pending[topic] += 1
        try:
            self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=payload,
                                     publish_time=publish, sequence=sequence)
        except OSError as exc:
            raise self._fail(exc, good) from exc
        self._after_io(good)

    def flush(self) -> None:
        """Finish the chunk in progress (if it holds messages) and hand it to the OS.

        :raises BagWriteError: as :meth:`write_raw`.
        """
        self._check_writable()
        good = self._sink.good
        try:
            self._writer.flush()
        except OSError as exc:
            raise self._fail(exc, good) from exc
        self._after_io(good)

    @property
    def message_count(self) -> int:
        """Messages written so far on all topics."""
        return sum(self.counts.values())

    @property
    def written_counts(self) -> Dict[str, int]:
        """Messages per topic in complete chunks of the file (handed to the OS): what a reader
        gets back. Lags :attr:`counts` by the chunk in progress; equal after a clean close."""
        return {t: n - self._pending[t] for t, n in self.counts.items()}

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def failed(self) -> bool:
        """True after a write error (:attr:`error`): nothing more is written."""
        return self.error is not None

    def close(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the
        footer, and close the file. Safe to call more than once.

        A failed writer (an earlier write error) only closes the file, which ends at the last
        complete record. If writing the last chunk or the summary fails here, the file is closed
        all the same and BagWriteError is raised (the writer is then failed as well).
        """
        if self._closed:
            return
        self._closed = True
        if self.error is not None:
            self._sink.close()
            return
        good = self._sink.good
        try:
            self._writer.finish()
        except OSError as exc:
            raise self._fail(exc, good) from exc
        else:
            self._after_io(good)
        finally:
            self._sink.close()

    # -- write-error bookkeeping -------------------------------------------------------------
    def _after_io(self, good_before: int) -> None:
        """A call that wrote to the file succeeded: a chunk written in it holds every pending
        message."""
        if self._sink.good > good_before:
            self._commit()

    def _commit(self) -> None:
        for t in self._pending:
            self._pending[t] = 0

    def _fail(self, exc: OSError, good_before: int) -> BagWriteError:
        """Mark the writer failed after ``exc``; returns the BagWriteError to raise.

        The first thing the mcap writer writes when it finishes a chunk is the chunk record
        itself (its message indexes follow in a second write); so if any write of the failing
        call completed, the chunk holding the pending messages is in the file.
        """
        if self._sink.good > good_before:
            self._commit()
        if self.error is None:
            self.error = BagWriteError(self.path, exc)
        return self.error

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is already closed')

    def _check_writable(self) -> None:
        if self.error is not None:   # (also once closed: the write error is the reason)
            raise self.error
        self._check_open()

    def __repr__(self) -> str:
        state = 'failed' if self.error is not None else 'closed' if self._closed else 'open'
        return f'BagWriter({self.path!r}, {state}, {self.message_count} messages)'
