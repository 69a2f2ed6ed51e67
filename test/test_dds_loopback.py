"""DDS traffic stays on the loopback interface under the default environment (issue 10, §3).

The default environment is what ``source scripts/env.sh`` sets in a clean shell
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the shipped Fast DDS profile, rmw_fastrtps_cpp),
with only ROS_DOMAIN_ID (a domain of this test's own) and ROS_LOG_DIR changed. The test
starts the real ``rig_node`` console script in that environment, talks to it from this
process (a LOCALHOST Context subscribing to the latched /rig/state), and checks:

1. the node's sockets (``/proc/PID/fd`` -> socket inodes, looked up in
   ``/proc/PID/net/{udp,udp6,tcp,tcp6}``): none is bound to the domain's multicast
   discovery port (7400 + 250 * domain: LOCALHOST must not join multicast discovery),
   no TCP socket listens on or connects to an address other than loopback, no UDP socket
   is connected to one;
2. the packets (needs CAP_NET_RAW, e.g. root as in CI; skipped otherwise): an AF_PACKET
   socket captures every interface while the two participants discover each other and the
   state message flows; every UDP/TCP packet from or to one of the node's ports was seen
   on the loopback interface, and some were (the capture works).

Why not "every bound address is 127.0.0.1": with LOCALHOST, Fast DDS still binds its
unicast receivers to 0.0.0.0 and keeps an output socket bound to each interface's address
(measured; the addresses it announces and the peers it sends to are local), so the bound
addresses alone do not tell where traffic goes; the capture does.

Control (by hand, 2026-12-17): with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET instead, check 1
fails (a socket on the multicast port) and so does check 2 (SPDP multicast to 239.255.0.1
leaving on eth0 from the socket bound to the interface's address).
"""

import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.ros, pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="reads /proc and uses AF_PACKET (Linux)")]

# RTPS well-known ports (DDSI-RTPS 2.x, 9.6.1.1): PB + DG * domain + d0
PORT_BASE, DOMAIN_GAIN = 7400, 250
ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4   # linux/if_packet.h: sll_pkttype of a packet this host sent


def _env_sh_environment(tmp_path):
    """What scripts/env.sh exports when sourced in a clean bash (only PATH, HOME and a
    venv location of the caller's kept)."""
    clean = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    if os.environ.get("HILL_RIG_VENV"):
        clean["HILL_RIG_VENV"] = os.environ["HILL_RIG_VENV"]
    out = subprocess.run(["bash", "-c", '. "$0" >/dev/null && env -0', str(REPO / "scripts" / "env.sh")],
                         env=clean, capture_output=True, timeout=30)
    if out.returncode != 0:
        pytest.skip(f"scripts/env.sh cannot be sourced here: {out.stderr.decode()[-300:]}")
    env = dict(item.split("=", 1) for item in out.stdout.decode().split("\0") if "=" in item)
    return env


def _socket_inodes(pid):
    found = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        m = re.fullmatch(r"socket:\[(\d+)\]", target)
        if m:
            found.add(m.group(1))
    return found


def _addr(hex_addr):
    """'0100007F:1B58' (kernel byte order) -> (ip string, port)."""
    ip_hex, port_hex = hex_addr.split(":")
    raw = bytes.fromhex(ip_hex)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:  # IPv6: four 32-bit words, each in host (little-endian) order
        ip = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    return ip, int(port_hex, 16)


def _node_sockets(pid):
    """[(proto, (local ip, port), (remote ip, port), tcp state)] of process pid's sockets."""
    inodes = _socket_inodes(pid)
    rows = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        path = Path(f"/proc/{pid}/net/{proto}")
        if not path.is_file():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                rows.append((proto, _addr(f[1]), _addr(f[2]), int(f[3], 16)))
    return rows


def _is_loopback(ip):
    return ip.startswith("127.") or ip == "::1" or ip.startswith("::ffff:127.")


class _Capture(threading.Thread):
    """Every IPv4/IPv6 UDP or TCP packet on every interface: (ifname, outgoing, proto,
    src ip, sport, dst ip, dport, first 4 payload bytes); outgoing = sent by this host
    (PACKET_OUTGOING), else received by it."""

    def __init__(self):
        super().__init__(daemon=True, name="packet-capture")
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.settimeout(0.2)
        self.packets = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            try:
                frame, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            p = self._parse(frame)
            if p is not None:
                self.packets.append((addr[0], addr[2] == PACKET_OUTGOING) + p)

    @staticmethod
    def _parse(frame):
        if len(frame) < 14:
            return None
        ethertype = struct.unpack("!H", frame[12:14])[0]
        ip = frame[14:]
        if ethertype == 0x0800 and len(ip) >= 20:
            ihl = (ip[0] & 0x0F) * 4
            proto = ip[9]
            src, dst = socket.inet_ntop(socket.AF_INET, ip[12:16]), socket.inet_ntop(socket.AF_INET, ip[16:20])
            l4 = ip[ihl:]
        elif ethertype == 0x86DD and len(ip) >= 40:
            proto = ip[6]
            src, dst = socket.inet_ntop(socket.AF_INET6, ip[8:24]), socket.inet_ntop(socket.AF_INET6, ip[24:40])
            l4 = ip[40:]
        else:
            return None
        if proto not in (6, 17) or len(l4) < 8:
            return None
        sport, dport = struct.unpack("!HH", l4[:4])
        if proto == 17:
            payload = l4[8:12]
        else:
            payload = l4[(l4[12] >> 4) * 4:][:4] if len(l4) >= 20 else b""
        return ("udp" if proto == 17 else "tcp"), src, sport, dst, dport, payload

    def close(self):
        self.stop.set()
        self.join(timeout=2.0)
        self.sock.close()


def _capture_or_none():
    try:
        return _Capture()
    except PermissionError:
        return None


@pytest.fixture
def default_env(tmp_path, ros_localhost_env, monkeypatch):
    env = _env_sh_environment(tmp_path)
    # the environment under test, as env.sh sets it by default
    assert env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    assert env.get("RMW_IMPLEMENTATION") == "rmw_fastrtps_cpp"
    assert env.get("FASTDDS_DEFAULT_PROFILES_FILE", "").endswith("fastdds_profile.xml")
    assert "ROS_STATIC_PEERS" not in env and "ROS_LOCALHOST_ONLY" not in env
    # a domain of this test's own (outside conftest's 1..100), logs in tmp
    domain = 101 + os.getpid() % 100
    env.update(ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(tmp_path / "log"))
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.setenv(key, env[key])  # this process's Context: the same environment
    return env, domain


def test_dds_traffic_of_a_node_stays_on_loopback(default_env, tmp_path):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    env, domain = default_env
    exe = Path(env["VIRTUAL_ENV"]) / "bin" / "rig_node"
    assert exe.is_file(), exe
    capture = _capture_or_none()
    if capture is not None:
        capture.start()
    proc = subprocess.Popen([str(exe), "--ros-args", "-p", "realtime_factor:=0.0"], env=env,
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    ctx = Context()
    node = None
    try:
        rclpy.init(context=ctx)
        node = rclpy.create_node("loopback_probe", context=ctx)
        got = []
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, "/rig/state", got.append, latched)
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 90.0
        while not got and time.monotonic() < end and proc.poll() is None:
            ex.spin_once(timeout_sec=0.1)
        assert proc.poll() is None, proc.stdout.read().decode()[-2000:]
        assert got, "no /rig/state from the rig node within 90 s (discovery on LOCALHOST failed)"
        t_more = time.monotonic() + 1.5  # a few more discovery rounds (0.5 s lease announcements)
        while time.monotonic() < t_more:
            ex.spin_once(timeout_sec=0.1)
        socks = _node_sockets(proc.pid)
        ex.shutdown(timeout_sec=1.0)
    finally:
        if capture is not None:
            capture.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)

    # 1. the node's sockets
    assert socks, "the node opened no UDP/TCP socket"
    mcast_port = PORT_BASE + DOMAIN_GAIN * domain
    listing = "\n".join(f"{p} {l[0]}:{l[1]} -> {r[0]}:{r[1]}" for p, l, r, _ in socks)
    assert not [s for s in socks if s[1][1] == mcast_port], (
        f"a socket is bound to the multicast discovery port {mcast_port}:\n{listing}")
    for proto, (lip, lport), (rip, rport), state in socks:
        if rport:  # connected (UDP connect() or a TCP connection)
            assert _is_loopback(rip), f"{proto} socket connected to {rip}:{rport}\n{listing}"
        if proto.startswith("tcp") and state == 0x0A:  # LISTEN
            assert _is_loopback(lip), f"TCP listening on {lip}:{lport}\n{listing}"
    # (protocol, port) of every socket of the node: UDP and TCP ports are separate spaces
    node_ports = {(proto[:3], lport) for proto, (_, lport), _, _ in socks}

    # 2. the packets
    if capture is None:
        pytest.skip("no CAP_NET_RAW: socket checks passed, packet capture skipped")

    def of_node(p):
        _, outgoing, proto, _, sport, _, dport, _ = p
        return (proto, sport if outgoing else dport) in node_ports

    ours = [p for p in capture.packets if of_node(p)]
    on_lo = [p for p in ours if p[0] == "lo"]
    elsewhere = [p for p in ours if p[0] != "lo"]
    assert not elsewhere, "packets of the node on other interfaces: " + ", ".join(
        f"{i} {'out' if o else 'in'} {pr} {s}:{sp} -> {d}:{dp}"
        for i, o, pr, s, sp, d, dp, _ in elsewhere[:10])
    assert any(p[-1] == b"RTPS" for p in on_lo), (
        f"no RTPS packet of the node captured on lo ({len(capture.packets)} packets seen): "
        f"the capture did not work")
    multicast = [p for p in on_lo if p[5].startswith("239.") or p[5].startswith("ff")]
    assert not multicast, f"{len(multicast)} multicast packets of the node on lo"
