"""The DDS transport the nodes choose (`dds.choose_transport`): with the LOCALHOST range a
running node's sockets are all bound to 127.0.0.1 and it maps no Fast DDS shared memory; the
choice can be turned off or pointed elsewhere; a profile that does not exist is refused
before anything starts."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from graph_helpers import module_domain, ros_env

from kinova_torque_ctrl.core.fields import ConfigError
from kinova_torque_ctrl.system.dds import PROFILE_VARS, choose_transport

DOMAIN = module_domain(11)


def test_choice_rules(tmp_path):
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert "127.0.0.1" in choose_transport(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert all(Path(env[k]).name == "fastdds_loopback_udp.xml" for k in PROFILE_VARS)
    # rmw's own defaults, on request
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "KTC_DDS_PROFILE": "rmw"}
    choose_transport(env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "KTC_DDS_PROFILE": "rmw"}
    # a graph across hosts: nothing is changed
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    choose_transport(env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    # the user's own profile wins
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": "x"}
    choose_transport(env)
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == "x"
    # another file, by path
    mine = tmp_path / "mine.xml"
    mine.write_text("<dds/>")
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "KTC_DDS_PROFILE": str(mine)}
    choose_transport(env)
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(mine.resolve())
    # a child of a node inherits the profile and gets LOCALHOST back (a test's environment):
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    choose_transport(env)
    child = {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert "127.0.0.1" in choose_transport(child)
    assert child["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    with pytest.raises(ConfigError, match="no such Fast DDS profile"):
        choose_transport({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                          "KTC_DDS_PROFILE": str(tmp_path / "missing.xml")})


def _sockets(pid: int) -> list[str]:
    """Local addresses of the process's UDP sockets (from /proc: no ss needed)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("udp", "udp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                hex_ip = f[1].split(":")[0]
                if table == "udp":
                    out.append(".".join(str(int(hex_ip[i:i + 2], 16)) for i in (6, 4, 2, 0)))
                else:
                    out.append(f"[{hex_ip}]")
    return out


@pytest.mark.graph
@pytest.mark.parametrize("profile,loopback_only", [(None, True), ("rmw", False)],
                         ids=["udp-loopback", "rmw-defaults"])
def test_a_running_node_binds_only_loopback(tmp_path, profile, loopback_only):
    env = ros_env(DOMAIN, tmp_path)
    env.pop("KTC_DDS_PROFILE", None)
    for k in PROFILE_VARS:
        env.pop(k, None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if profile:
        env["KTC_DDS_PROFILE"] = profile
    log = tmp_path / "task_qp.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-m", "kinova_torque_ctrl.nodes.task_qp"],
                                env=env, stdout=f, stderr=subprocess.STDOUT)
    try:
        # Until the node spins (its "DDS: ..." line comes once it is built, the compiled
        # tick's cache loaded: a second or more after its sockets), then its transports.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None \
                and "DDS: " not in log.read_text(errors="replace"):
            time.sleep(0.1)
        socks: list[str] = []
        while time.monotonic() < deadline and proc.poll() is None:
            socks = _sockets(proc.pid)
            if len(socks) >= 4:  # metatraffic + user traffic, unicast, in and out
                time.sleep(1.0)  # let it finish setting up its transports
                socks = _sockets(proc.pid)
                break
            time.sleep(0.2)
        maps = Path(f"/proc/{proc.pid}/maps").read_text()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    out = log.read_text(errors="replace")
    assert socks, out
    shm = [line for line in maps.splitlines() if "/dev/shm/fast" in line]
    if loopback_only:
        assert set(socks) == {"127.0.0.1"}, socks
        assert shm == [], shm[:3]
        assert "UDPv4 on 127.0.0.1 only" in out
    else:  # what the profile is for: rmw's LOCALHOST binds elsewhere too, and maps SHM
        assert set(socks) != {"127.0.0.1"} or shm, (socks, shm[:3])


@pytest.mark.graph
def test_a_missing_profile_is_refused_before_anything_starts(tmp_path):
    env = ros_env(DOMAIN, tmp_path)
    env["KTC_DDS_PROFILE"] = str(tmp_path / "nope.xml")
    for k in PROFILE_VARS:
        env.pop(k, None)
    r = subprocess.run([sys.executable, "-m", "kinova_torque_ctrl.nodes.inner_loop"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "KTC_DDS_PROFILE" in r.stderr and "nope.xml" in r.stderr
    assert "Traceback" not in r.stderr
