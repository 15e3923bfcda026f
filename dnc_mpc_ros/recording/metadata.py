"""rosbag2 ``metadata.yaml`` (version 9), as :class:`~dnc_mpc_ros.recording.bags.BagWriter` and
``dnc-mpc bag repair`` write it.

The fields and their conventions are those of rosbags' ``Writer.close`` (rosbags 0.11.9), which
the recorder used before it wrote its own MCAP: ``version`` 9 (string QoS enums, what ROS 2
Jazzy's rosbag2 reads), ``ros_distro: rosbags``, ``starting_time`` 2**63-1 and ``duration`` 0
for a bag without messages, per-file entries under ``files``. The YAML text differs from
rosbags' only in line folding (PyYAML's C emitter, ten times faster than ruamel; the parsed
document is the same, tested). The file is always replaced atomically (temporary file, then
``os.replace``), so a reader never sees half of it.

The value of the MCAP channel metadata key ``offered_qos_profiles`` is produced byte for byte as
rosbags stores it (:func:`qos_channel_metadata`), so rosbags matches the channels of the MCAP
with the topics of ``metadata.yaml`` exactly as before.
"""
from __future__ import annotations

import functools
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from io import StringIO
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

#: rosbag2 metadata version written by ROS 2 Jazzy's rosbag2 (string QoS enums).
ROSBAG2_VERSION = 9
#: ``starting_time`` of a bag without messages (rosbag2's and rosbags' "no time yet").
EMPTY_START_NS = 2**63 - 1
METADATA_FILE = 'metadata.yaml'
#: ``ros_distro`` as rosbags writes it (kept so that bags stay as they were).
ROS_DISTRO = 'rosbags'

_Dumper = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_Loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class TopicInfo(NamedTuple):
    """One topic of a bag: what ``topics_with_message_count[].topic_metadata`` holds."""

    name: str
    msgtype: str                        # 'std_msgs/msg/Float64'
    serialization_format: str           # 'cdr'
    offered_qos_profiles: tuple[Qos, ...]
    type_description_hash: str          # 'RIHS01_...' or ''


class FileStats(NamedTuple):
    """Message count and time span of one storage file (``files[]`` of the metadata)."""

    name: str                 # relative to the bag directory, e.g. 'bag.mcap'
    message_count: int
    start_ns: int | None      # None without messages
    end_ns: int | None


@functools.cache
def jazzy_typestore():
    """The rosbags ROS 2 Jazzy typestore (built once per process)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def qos_channel_metadata(profiles: Sequence[Qos]) -> str:
    """The MCAP channel metadata value ``offered_qos_profiles``, exactly as rosbags writes it."""
    from ruamel.yaml import YAML
    stream = StringIO()
    dumper = YAML(typ='safe')
    dumper.default_flow_style = False
    dumper.dump(dump_qos_v9(list(profiles)), stream)
    return stream.getvalue().strip()


def parse_channel_qos(value: str) -> tuple[Qos, ...]:
    """The QoS profiles of an MCAP channel's ``offered_qos_profiles`` value, normalized as
    rosbags reads them (parsed with PyYAML's C loader first: rosbags' ruamel is ~10x slower);
    raises ValueError on malformed YAML."""
    try:
        items = yaml.load(value, Loader=_Loader) if value else []
        return tuple(parse_qos(items or []))
    except Exception as exc:  # noqa: BLE001 - YAMLError, rosbags' errors, KeyError, TypeError
        raise ValueError(f'offered_qos_profiles: {exc}') from exc


def bag_info(storage_identifier: str, topics: Sequence[TopicInfo],
             topic_counts: Mapping[str, int], files: Sequence[FileStats], *,
             custom_data: Mapping[str, str] | None = None,
             ros_distro: str = ROS_DISTRO) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag.

    Args:
        storage_identifier: ``'mcap'`` or ``'sqlite3'``.
        topics: Every topic, in channel (connection) order.
        topic_counts: Messages per topic name (missing: 0).
        files: The storage files in order, with their own counts and time spans.
        custom_data: rosbag2's ``custom_data`` (None is written as ``null``, as rosbags does).
        ros_distro: The ``ros_distro`` field.
    """
    spans = [(f.start_ns, f.end_ns) for f in files if f.message_count and f.start_ns is not None]
    start = min((s for s, _ in spans), default=EMPTY_START_NS)
    end = max((e for _, e in spans), default=0)
    return {
        'version': ROSBAG2_VERSION,
        'storage_identifier': storage_identifier,
        'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': max(0, end - start)},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': t.name,
                    'type': t.msgtype,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': dump_qos_v9(list(t.offered_qos_profiles)),
                    'type_description_hash': t.type_description_hash,
                },
                'message_count': int(topic_counts.get(t.name, 0)),
            }
            for t in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'files': [_file_entry(f) for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }


def _file_entry(stats: FileStats) -> dict[str, Any]:
    start = stats.start_ns if stats.message_count and stats.start_ns is not None \
        else EMPTY_START_NS
    end = stats.end_ns if stats.message_count and stats.end_ns is not None else 0
    return {'path': stats.name, 'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': max(0, end - start)},
            'message_count': stats.message_count}


def dump_info(info: Mapping[str, Any]) -> str:
    """YAML text of a ``rosbag2_bagfile_information`` mapping (keys sorted, block style); the
    value of the MCAP ``rosbag2`` metadata record's ``serialized_metadata``, stripped."""
    return yaml.dump(dict(info), Dumper=_Dumper, default_flow_style=False, sort_keys=True,
                     width=1 << 16).strip()


#: integers from here on stand for the numbers of a metadata template (see render_metadata)
_SENTINEL = 7_346_921_508_000_000_000
_SENTINEL_RE = re.compile(r'(?<![\w.])7346921508\d{9}(?![\w.])')
_TEMPLATES: dict[str, str] = {}
_MAX_TEMPLATES = 16


def _masked(obj: Any, values: list[int]) -> Any:
    """``obj`` with every int (not bool) replaced by a sentinel, the ints appended to
    ``values``."""
    if isinstance(obj, bool) or not isinstance(obj, (int, dict, list)):
        return obj
    if isinstance(obj, int):
        values.append(obj)
        return _SENTINEL + len(values) - 1
    if isinstance(obj, dict):
        return {k: _masked(v, values) for k, v in obj.items()}
    return [_masked(v, values) for v in obj]


def render_metadata(info: Mapping[str, Any]) -> str:
    """The text of ``metadata.yaml`` for ``info``: exactly PyYAML's dump of it (keys sorted,
    block style), rendered from a cached template when only numbers changed. A checkpoint
    rewrites metadata.yaml with new counts and times: dumping it anew cost some 4 ms of a
    5 ms checkpoint, filling a template costs a few per cent of that."""
    values: list[int] = []
    masked = {'rosbag2_bagfile_information': _masked(dict(info), values)}
    key = repr(masked)
    template = _TEMPLATES.get(key)
    if template is None:
        template = yaml.dump(masked, Dumper=_Dumper, default_flow_style=False, sort_keys=True,
                             width=1 << 16)
        if len(_TEMPLATES) >= _MAX_TEMPLATES:
            _TEMPLATES.clear()
        _TEMPLATES[key] = template
    return _SENTINEL_RE.sub(lambda m: str(values[int(m.group()) - _SENTINEL]), template)


def write_metadata(bag_dir: str | Path, info: Mapping[str, Any]) -> int:
    """Replace ``bag_dir/metadata.yaml`` atomically with ``info``; return the bytes written."""
    data = render_metadata(info).encode('utf8')
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_suffix('.yaml.tmp')
    with open(tmp, 'wb') as stream:
        stream.write(data)
    os.replace(tmp, path)
    return len(data)


def read_metadata(bag_dir: str | Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of ``bag_dir/metadata.yaml``.

    Raises:
        FileNotFoundError: There is no metadata.yaml.
        ValueError: It is not YAML or not rosbag2 metadata; the message names the file.
    """
    path = Path(bag_dir) / METADATA_FILE
    text = path.read_text(encoding='utf8')
    try:
        doc = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ValueError(f'{path}: not YAML ({exc})') from exc
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise ValueError(f'{path}: no rosbag2_bagfile_information mapping')
    return info


def topic_hashes(info: Mapping[str, Any] | None) -> dict[tuple[str, str], str]:
    """``(topic, type) -> type_description_hash`` of a metadata mapping (empty if None or
    malformed): what a repair keeps from the metadata it replaces."""
    out: dict[tuple[str, str], str] = {}
    try:
        for entry in (info or {}).get('topics_with_message_count') or ():
            meta = entry['topic_metadata']
            if meta.get('type_description_hash'):
                out[(meta['name'], meta['type'])] = str(meta['type_description_hash'])
    except (KeyError, TypeError, AttributeError):
        return {}
    return out


def type_hash(msgtype: str, known: Mapping[tuple[str, str], str] | None = None,
              topic: str = '') -> str:
    """``type_description_hash`` of ``msgtype``: from ``known`` (keyed by topic and type), else
    the Jazzy typestore's RIHS01 hash, else ''."""
    if known and (topic, msgtype) in known:
        return known[(topic, msgtype)]
    store = jazzy_typestore()
    if msgtype in store.fielddefs:
        return store.hash_rihs01(msgtype)
    return ''


def same_content(a: Mapping[str, Any], b: Mapping[str, Any],
                 ignore: Iterable[str] = ()) -> bool:
    """Whether two metadata mappings say the same, normalized through YAML (``ignore``: top-level
    keys left out of the comparison)."""
    skip = set(ignore)
    def norm(info: Mapping[str, Any]) -> Any:
        return yaml.safe_load(dump_info({k: v for k, v in info.items() if k not in skip}))
    try:
        return norm(a) == norm(b)
    except yaml.YAMLError:
        return False
