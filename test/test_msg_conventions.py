"""msg_conventions.md must list exactly the topics of rfgun_ros/topics.py, with the same type,
unit, QoS, publisher and subscribers (the document cannot drift from the code)."""
import re
from pathlib import Path

from rfgun_ros import topics

DOC = Path(__file__).resolve().parent.parent / "msg_conventions.md"


def _rows():
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\| `(/[^`]*)` \| `([^`]*)` \|(.*)\|$", line)
        if m:
            cells = [c.strip() for c in m.group(3).split("|")]
            rows[m.group(1)] = (m.group(2), cells)
    return rows


def test_every_topic_documented_once_with_its_type_and_qos():
    rows = _rows()
    assert set(rows) == {t.name for t in topics.TOPICS}
    for t in topics.TOPICS:
        type_name, cells = rows[t.name]
        unit, rate, qos, pub, subs = cells[0], cells[1], cells[2], cells[3], cells[4]
        assert type_name == t.type_name
        assert unit == t.unit and rate == t.rate
        rel, dur, hist, depth = topics.QOS_PROFILES[t.qos]
        assert qos == f"{rel}, {dur}, {hist} {depth}"
        assert pub == t.publisher
        assert [s.strip() for s in subs.split(",")] == list(t.subscribers)


def test_commands_are_reliable():
    for name in (topics.VALVE_COMMAND, topics.FORWARD_POWER):
        assert topics.QOS_PROFILES[topics.TOPIC_BY_NAME[name].qos][0] == "reliable"
