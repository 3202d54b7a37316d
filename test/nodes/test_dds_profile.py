"""The shipped Fast DDS profile for large best-effort frames: valid, installed, in effect in a node started with it."""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from conftest import NodeProcess

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / 'config' / 'fastdds_large_frames.xml'
NS = {'dds': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
VGA_BGR8 = 640 * 480 * 3


def test_the_profile_is_fast_dds_xml_with_a_large_segment_and_udp_kept():
    root = ET.parse(PROFILE).getroot()
    assert root.tag == f"{{{NS['dds']}}}dds"
    transports = {t.findtext('dds:transport_id', namespaces=NS): t
                  for t in root.iterfind('dds:profiles/dds:transport_descriptors/dds:transport_descriptor', NS)}
    kinds = {i: t.findtext('dds:type', namespaces=NS) for i, t in transports.items()}
    assert sorted(kinds.values()) == ['SHM', 'UDPv4']       # other machines are still reached over UDP
    shm = next(t for t in transports.values() if t.findtext('dds:type', namespaces=NS) == 'SHM')
    assert int(shm.findtext('dds:segment_size', namespaces=NS)) >= 10 * VGA_BGR8
    participant = root.find('dds:profiles/dds:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    used = [e.text for e in participant.iterfind('dds:rtps/dds:userTransports/dds:transport_id', NS)]
    assert sorted(used) == sorted(transports)
    assert participant.findtext('dds:rtps/dds:useBuiltinTransports', namespaces=NS) == 'false'


def test_setup_py_installs_the_profile_beside_the_yaml():
    """setup.py's data_files put config/*.xml into share/place_recognition/config (test_install builds it)."""
    text = (ROOT / 'setup.py').read_text()
    line = next(line for line in text.splitlines() if "'/config'" in line)
    assert "glob('config/*.xml')" in line and PROFILE.parent.name == 'config'


def _segments(pid: int) -> dict[str, int]:
    """Bytes mapped by process `pid` from each Fast DDS shared-memory segment (not its port files)."""
    sizes: dict[str, int] = {}
    for line in Path(f'/proc/{pid}/maps').read_text().splitlines():
        path = line.split()[-1]
        if path.startswith('/dev/shm/fastrtps_') and '_port' not in path:
            start, end = (int(x, 16) for x in line.split()[0].split('-'))
            sizes[path] = sizes.get(path, 0) + end - start
    return sizes


def test_a_node_started_with_the_profile_uses_its_segment_and_fast_dds_reads_the_variable(live_model, tmp_path,
                                                                                          monkeypatch):
    """With the profile: the node starts, Fast DDS says nothing, and the node maps a 16 MB segment; without
    it the segments stay at Fast DDS's 0.5 MB default; a broken profile is reported by Fast DDS."""
    broken = tmp_path / 'broken.xml'
    broken.write_text(PROFILE.read_text().replace('<segment_size>', '<segment_sise>').replace('</segment_size>',
                                                                                              '</segment_sise>'))
    model = {'model': str(live_model[1])}
    for variable in VARIABLES:
        monkeypatch.delenv(variable, raising=False)
    # each alone in a domain of its own (a node maps the segments of the peers it hears as well)
    domain = int(os.environ['ROS_DOMAIN_ID'])
    alone = [{'ROS_DOMAIN_ID': str(100 + (domain + k) % 100)} for k in range(3)]
    started = {
        'profile': NodeProcess('place_node', model, env={**alone[0], **{v: str(PROFILE) for v in VARIABLES}}),
        'default': NodeProcess('place_node', model, env=alone[1]),
        'broken': NodeProcess('place_node', model, env={**alone[2], **{v: str(broken) for v in VARIABLES}}),
    }
    try:
        for n in started.values():
            n.wait_ready()
        with_profile = _segments(started['profile'].proc.pid)
        assert max(with_profile.values()) >= 16 * 2**20, with_profile
        assert 'XMLPARSER' not in started['profile'].output, started['profile'].output
        default = _segments(started['default'].proc.pid)
        assert default and max(default.values()) < 2**20, default
        assert 'XMLPARSER Error' in re.sub(r'\x1b\[[0-9;]*m', '', started['broken'].output), started['broken'].output
    finally:
        codes = {name: n.stop() for name, n in started.items()}
    assert codes == {'profile': 0, 'default': 0, 'broken': 0}, {k: n.output for k, n in started.items()}
