"""Every key the nodes publish on /diagnostics is a row of docs/ros2.md's tables, and every row is a key they
publish: the counters are documented one by one, under the names they have."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

DOCS = (Path(__file__).resolve().parents[2] / 'docs' / 'ros2.md').read_text()


def documented(heading: str) -> set[str]:
    """The keys of the table after `heading` (a row names one or several: `a`, `b`)."""
    table = DOCS[DOCS.index(heading):]
    rows = re.findall(r'^\| (`[^|]+`) \|', table[:table.index('\n\n', table.index('|---'))], re.MULTILINE)
    return {key for row in rows for key in re.findall(r'`([^`]+)`', row)}


def published(node) -> set[str]:
    statuses = []
    node._diag_pub.publish = lambda m: statuses.append(m.status[0])
    node._publish_diagnostics()
    return {kv.key for kv in statuses[-1].values}


@pytest.mark.parametrize('node_name, heading', [('place_node', "The place node's keys"),
                                                ('sift_node', "The SIFT node's keys")])
def test_every_diagnostics_key_is_documented_under_its_name(probe, live_model, node_name, heading):
    from place_recognition.nodes.place_node import PlaceNode
    from place_recognition.nodes.sift_node import SiftNode
    cls = PlaceNode if node_name == 'place_node' else SiftNode
    node = cls(namespace='/diagnostics_docs', parameter_overrides=[Parameter('model', value=str(live_model[1]))])
    try:
        if cls is PlaceNode:
            node.counters.bad_by_kind['too large'] = 1          # a kind seen: its key appears
        keys, rows = published(node), documented(heading)
    finally:
        node.close()
        node.destroy_node()
    if cls is PlaceNode:
        keys = {'frames bad: <kind>' if k.startswith('frames bad: ') else k for k in keys}
    assert keys - rows == set(), f'published, not in the table of docs/ros2.md: {sorted(keys - rows)}'
    assert rows - keys == set(), f'in the table, not published: {sorted(rows - keys)}'
