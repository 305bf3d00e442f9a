"""Pure parts of the multi-host tools (no root, no processes): the frame classifier of
rfgun_ros.deploy.sniff, the discovery environment / command prefix of NetnsLab and the link-cut
test's Fast DDS profile."""
from __future__ import annotations

import struct
import xml.etree.ElementTree as ET

from rfgun_ros.deploy.netns import NetnsLab
from rfgun_ros.deploy.sniff import classify
from rfgun_ros.resources import config_path

from .harness import SHORT_LEASE_PROFILE, participant_lease_s

_NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def _udp_frame(src: bytes, dst: bytes, dport: int) -> bytes:
    eth = b"\x02" * 6 + b"\x04" * 6 + struct.pack("!H", 0x0800)
    ip = bytes([0x45, 0, 0, 28, 0, 0, 0, 0, 64, 17, 0, 0]) + src + dst
    return eth + ip + struct.pack("!HHHH", 40000, dport, 8, 0)


def test_classify_tells_multicast_from_unicast():
    a, b = bytes([198, 18, 7, 1]), bytes([198, 18, 7, 2])
    assert classify(_udp_frame(a, b, 7410)) == ("ipv4_unicast", ("198.18.7.1", "198.18.7.2", "udp", 7410))
    # the RTPS discovery multicast group of domain 0 (SUBNET discovery would send these)
    assert classify(_udp_frame(a, bytes([239, 255, 0, 1]), 7400))[0] == "ipv4_multicast"
    assert classify(_udp_frame(a, bytes([224, 0, 0, 22]), 0))[0] == "ipv4_multicast"     # IGMPv3 reports
    assert classify(_udp_frame(a, bytes([198, 18, 7, 255]), 9))[0] == "ipv4_broadcast"
    arp = b"\xff" * 6 + b"\x04" * 6 + struct.pack("!H", 0x0806) + b"\x00" * 28
    assert classify(arp) == ("arp", ("arp",))
    assert classify(b"\x00" * 12 + struct.pack("!H", 0x86DD) + b"\x00" * 40)[0] == "ipv6"


def test_lab_environment_names_the_other_hosts(tmp_path):
    lab = NetnsLab(["plant", "ctrl", "rec"], tmp_path, tag="rfgx")
    env = lab.ros_env("ctrl", {"ROS_LOCALHOST_ONLY": "1", "ROS_DOMAIN_ID": "7"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_STATIC_PEERS"] == "198.18.7.1;198.18.7.3"        # plant and rec, not itself
    assert "ROS_LOCALHOST_ONLY" not in env and env["ROS_DOMAIN_ID"] == "7"
    pre = lab.prefix("rec")
    assert pre[:4] == ["ip", "netns", "exec", "rfgx-rec"] and pre[-1] == str(tmp_path / "shm-rec")
    assert len({h.address for h in lab.hosts.values()}) == 3 and lab.switch == "rfgx-switch"


def test_no_lab_without_root_or_ip(monkeypatch):
    import rfgun_ros.deploy.netns as netns
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    assert netns.unavailable_reason() == "network namespaces need root (ip netns add)"
    monkeypatch.setattr(netns.os, "geteuid", lambda: 0)
    monkeypatch.setattr(netns.shutil, "which", lambda _name: None)
    assert netns.unavailable_reason() == "the ip command (iproute2) is not installed"


def test_short_lease_profile_is_the_deployment_one_plus_the_lease_only():
    """The test-only profile keeps config/fastdds.xml's writer profile unchanged and
    sets nothing of the participant but its lease: locators, transports and initial peers stay
    rmw_fastrtps's (ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS applied on top)."""
    test_root = ET.parse(SHORT_LEASE_PROFILE).getroot()
    shipped_root = ET.parse(config_path("fastdds.xml")).getroot()
    writers = [[ET.tostring(e) for e in r.iterfind("f:data_writer", _NS)] for r in (test_root, shipped_root)]
    assert writers[0] == writers[1] and len(writers[0]) == 1
    assert shipped_root.find("f:participant", _NS) is None        # (the deployment keeps Fast DDS's lease)
    (part,) = test_root.iterfind("f:participant", _NS)
    assert part.get("is_default_profile") == "true"
    leaves = sorted(e.tag.split("}")[1] for e in part.iter() if len(e) == 0)
    assert leaves == ["nanosec", "nanosec", "sec", "sec"], leaves       # leaseDuration, leaseAnnouncement
    (disc,) = part.iterfind("f:rtps/f:builtin/f:discovery_config", _NS)
    assert sorted(e.tag.split("}")[1] for e in disc) == ["leaseAnnouncement", "leaseDuration"]
    assert participant_lease_s(SHORT_LEASE_PROFILE) == 6.0
