"""Complete ROS 2 message definitions (``ros2msg`` schema text) for MCAP bags.

The text has the layout that ``ros2 bag record`` writes (rosbag2's local message definition
source, see ros2/rosbag2 ``docs/message_definition_encoding.md``):

* the root ``.msg`` file text, verbatim (comments included), first and without delimiter;
* then every message type it depends on, recursively and each exactly once, in depth-first
  order with the dependencies of one message sorted by name, each preceded by ``"\\n"``, a line
  of 80 ``=`` and a line ``MSG: pkg/Name``.

Definitions are read from ``share/<pkg>/msg/<Name>.msg`` of the ament index (via
``ament_index_python`` when it is importable and ``AMENT_PREFIX_PATH`` is set, otherwise by
scanning each prefix of ``AMENT_PREFIX_PATH`` and ``sys.prefix``). This module never imports rclpy.
"""

from __future__ import annotations

import os
import re
import sys
import threading
from typing import Dict, List, Optional, Tuple

from rfgun_ros.errors import BagError

__all__ = ['message_definition', 'normalize_type_name', 'find_msg_file', 'msg_dependencies',
           'clear_cache', 'DELIMITER']

#: The line that separates two definitions (80 '=' characters).
DELIMITER = '=' * 80

#: Primitive (builtin) field types of the ROS 2 .msg format.
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})

_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE_RE = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')
# Base type at the start of a field/constant line: 'pkg/Name', 'Name', 'string' (followed by an
# optional '<=N' bound and/or '[...]' array suffix).
_FIELD_TYPE_RE = re.compile(rf'^({_NAME}(?:/{_NAME}){{0,2}})(?:<=\d+)?(?:\[[^\]]*\])?$')

_cache: Dict[Tuple[str, str], str] = {}
_lock = threading.Lock()


def normalize_type_name(type_name: str) -> Tuple[str, str]:
    """Split ``pkg/msg/Name`` or ``pkg/Name`` into ``(pkg, Name)``.

    Raises BagError for anything else (including services and actions).
    """
    m = _TYPE_RE.match(type_name.strip()) if isinstance(type_name, str) else None
    if m is None:
        raise BagError(f'invalid ROS message type name {type_name!r}: '
                       f"expected 'pkg/msg/Name' or 'pkg/Name'")
    pkg, interface, name = m.groups()
    if interface not in (None, 'msg'):
        raise BagError(f'{type_name!r} is not a message type (only pkg/msg/Name is supported)')
    return pkg, name


def _prefixes() -> List[str]:
    out: List[str] = []
    for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if p and p not in out:
            out.append(p)
    if sys.prefix not in out:
        out.append(sys.prefix)
    return out


def find_msg_file(pkg: str, name: str) -> Optional[str]:
    """Path of ``share/<pkg>/msg/<name>.msg`` in the ament index, or None if not found."""
    if os.environ.get('AMENT_PREFIX_PATH'):
        try:
            from ament_index_python.packages import get_package_share_directory
        except ImportError:
            pass
        else:
            try:
                candidate = os.path.join(get_package_share_directory(pkg), 'msg', name + '.msg')
            except (LookupError, ValueError, OSError):
                candidate = None
            if candidate and os.path.isfile(candidate):
                return candidate
    for prefix in _prefixes():
        candidate = os.path.join(prefix, 'share', pkg, 'msg', name + '.msg')
        if os.path.isfile(candidate):
            return candidate
    return None


def msg_dependencies(text: str, package: str) -> List[str]:
    """Sorted ``pkg/Name`` message types referenced by the fields of one ``.msg`` text.

    Primitive types (also bounded strings and arrays of them), comments, constants and default
    values are skipped; a type without package refers to ``package``; ``pkg/msg/Name`` is
    shortened to ``pkg/Name``.
    """
    deps = set()
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith('#'):
            continue
        token = line.split(None, 1)[0]
        m = _FIELD_TYPE_RE.match(token)
        if m is None:
            raise BagError(f'cannot parse field type {token!r} in line {raw!r} '
                           f'of a {package} message definition')
        base = m.group(1)
        if base in PRIMITIVE_TYPES:
            continue
        parts = base.split('/')
        if len(parts) == 1:
            deps.add(f'{package}/{base}')
        elif len(parts) == 2:
            deps.add(base)
        elif parts[1] == 'msg':
            deps.add(f'{parts[0]}/{parts[2]}')
        else:
            raise BagError(f'field type {base!r} in a {package} message is not a message type')
    return sorted(deps)


def _read_definition(pkg: str, name: str, root: str) -> str:
    path = find_msg_file(pkg, name)
    if path is None:
        searched = ', '.join(_prefixes())
        detail = '' if f'{pkg}/{name}' == root else f' (needed by {root})'
        raise BagError(f'no message definition found for {pkg}/msg/{name}{detail}: '
                       f'share/{pkg}/msg/{name}.msg is in none of the prefixes {searched} '
                       f'(set AMENT_PREFIX_PATH)')
    try:
        with open(path, encoding='utf-8') as f:
            return f.read()
    except OSError as exc:
        raise BagError(f'cannot read message definition {path}: {exc}') from exc


def _build(pkg: str, name: str) -> str:
    root = f'{pkg}/{name}'
    seen = {root}
    texts: Dict[str, str] = {}

    def text_of(full: str) -> str:
        if full not in texts:
            p, n = full.split('/')
            texts[full] = _read_definition(p, n, root)
        return texts[full]

    def append(full: str, depth: int) -> str:
        if depth > 64:
            raise BagError(f'message definition of {root} nests deeper than 64 levels')
        text = text_of(full)
        result = text
        for dep in msg_dependencies(text, full.split('/')[0]):
            if dep in seen:
                continue
            seen.add(dep)
            result += '\n' + DELIMITER + '\n' + f'MSG: {dep}\n' + append(dep, depth + 1)
        return result

    return append(root, 0)


def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` definition of ``type_name`` (``pkg/msg/Name`` or ``pkg/Name``).

    Raises BagError naming the type when it or one of its dependencies cannot be found.
    Results are cached per (type, AMENT_PREFIX_PATH).
    """
    pkg, name = normalize_type_name(type_name)
    key = (f'{pkg}/{name}', os.environ.get('AMENT_PREFIX_PATH', ''))
    with _lock:
        cached = _cache.get(key)
    if cached is not None:
        return cached
    text = _build(pkg, name)
    with _lock:
        _cache[key] = text
    return text


def clear_cache() -> None:
    """Forget cached definitions (e.g. after changing AMENT_PREFIX_PATH in tests)."""
    with _lock:
        _cache.clear()
