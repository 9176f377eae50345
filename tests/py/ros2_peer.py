"""An independent ROS 2 peer for a1legd's ROS 2 interface: Eclipse Cyclone DDS from PyPI
(`cyclonedds`), with the ROS 2 message types written here as IDL structs (ROS 2's DDS names:
`<package>::msg::dds_::<Type>_` on topics `rt/<name>`), XCDR1 as ROS 2's own middleware uses.

It runs inside a network namespace of its own with only loopback (ros2_interface.rs starts
it under `unshare -n`): it brings `lo` up, pins Cyclone to it, starts a1legd itself (so the
daemon shares the namespace) and drives one scenario; DDS discovery never leaves loopback.

  out: for SECONDS, read joint_states, joint_states_desired and diagnostics; the daemon's
       deadline misses over 10 s without, then 20 s with, a subscriber that never reads.
  in:  stream the twelve joints (streamed_path.py) at 50 Hz as single-point
       JointTrajectory messages with velocities, naming the joints in a shuffled order, then
       at 500 Hz as 12-value commands, continuing the same path; then a command outside the
       band, a trajectory with unknown joints and a too-short command; then stop and let the
       legs hold the last point. Reports the status before, between and after.

Prints one JSON object. Usage:
  python ros2_peer.py out|in A1LEGD CONFIG STATUS_SOCKET DOMAIN SECONDS
"""

import fcntl
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass

SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1


def loopback_up():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flags = struct.unpack("16sH", fcntl.ioctl(s, SIOCGIFFLAGS, struct.pack("16sH", b"lo", 0))[:18])[1]
    fcntl.ioctl(s, SIOCSIFFLAGS, struct.pack("16sH", b"lo", flags | IFF_UP))
    # The namespace's own interfaces (sysfs would show the mounter's).
    return sorted(name for _, name in socket.if_nameindex())


# Cyclone reads its configuration when the first participant is made: set it before import.
os.environ["CYCLONEDDS_URI"] = (
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name=\"lo\"/>"
    "</Interfaces></General></Domain></CycloneDDS>"
)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclass
class JointTrajectoryPoint(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectoryPoint_"):
    positions: sequence[float64]
    velocities: sequence[float64]
    accelerations: sequence[float64]
    effort: sequence[float64]
    time_from_start: Duration


@dataclass
class JointTrajectory(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectory_"):
    header: Header
    joint_names: sequence[str]
    points: sequence[JointTrajectoryPoint]


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: uint32
    stride: uint32


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout
    data: sequence[float64]


QOS = Qos(
    Policy.Reliability.Reliable(duration(milliseconds=100)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(10),
    Policy.DataRepresentation(use_cdrv0_representation=True),
)

ROBOT_NAMES = [f"{leg}_{joint}_joint" for leg in ("FR", "FL", "RR", "RL") for joint in ("hip", "thigh", "calf")]
# Any order will do: the daemon places each value by its joint's name.
SHUFFLED = list(reversed(ROBOT_NAMES))


def status(sock_path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(2)
    s.connect(sock_path)
    s.sendall(b'{"cmd":"status"}\n')
    data = b""
    while not data.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk:
            break
        data += chunk
    return json.loads(data)


def wait_for(sock_path, pred, seconds, what):
    end = time.monotonic() + seconds
    last = None
    while time.monotonic() < end:
        try:
            last = status(sock_path)
            if pred(last):
                return last
        except OSError:
            pass
        time.sleep(0.05)
    raise SystemExit(json.dumps({"error": f"timed out waiting for {what}", "last": last}))


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def read_for(reader, seconds, keep):
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for s in reader.take(N=200):
            if isinstance(s, IdlStruct):
                out.append(keep(s))
        time.sleep(0.002)
    return out


def misses(sock_path):
    s = status(sock_path)["status"]
    return s["loop_counters"]["ticks"], s["timing"]["deadline_misses"]


def scenario_out(dp, sock_path, seconds):
    js = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=QOS)
    desired = DataReader(dp, Topic(dp, "rt/joint_states_desired", JointState), qos=QOS)
    diag = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=QOS)
    time.sleep(1.0)  # discovery
    states, desired_states, diagnostics = [], [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for s in js.take(N=500):
            if isinstance(s, IdlStruct):
                states.append([stamp_ns(s.header), list(s.name), list(s.position), list(s.velocity), list(s.effort)])
        for s in desired.take(N=500):
            if isinstance(s, IdlStruct):
                desired_states.append([stamp_ns(s.header), list(s.position)])
        for s in diag.take(N=50):
            if isinstance(s, IdlStruct):
                diagnostics.append([{"name": st.name, "level": st.level, "message": st.message,
                                     "values": {kv.key: kv.value for kv in st.values}}
                                    for st in s.status])
        time.sleep(0.002)
    # Deadline misses: 10 s with the readers above gone quiet, then 20 s with a subscriber
    # that never reads.
    t0, m0 = misses(sock_path)
    time.sleep(10)
    t1, m1 = misses(sock_path)
    slow = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=QOS)  # noqa: F841
    time.sleep(20)
    t2, m2 = misses(sock_path)
    return {
        "states": states,
        "desired": desired_states[:50],
        "desired_count": len(desired_states),
        "diagnostics": diagnostics[-5:],
        "diagnostics_count": len(diagnostics),
        "baseline": [t1 - t0, m1 - m0],
        "slow_subscriber": [t2 - t1, m2 - m1],
    }


def trajectory(names, points):
    """points: (time_from_start, positions, velocities or [])."""
    now = time.time_ns()
    return JointTrajectory(
        header=Header(stamp=Time(sec=now // 10**9, nanosec=now % 10**9), frame_id=""),
        joint_names=names,
        points=[
            JointTrajectoryPoint(
                positions=q, velocities=dq, accelerations=[], effort=[],
                time_from_start=Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9))),
            )
            for t, q, dq in points
        ],
    )


def commands(values):
    return Float64MultiArray(layout=MultiArrayLayout(dim=[], data_offset=0), data=values)


def scenario_in(dp, sock_path, seconds):
    import streamed_path

    jt = DataWriter(dp, Topic(dp, "rt/joint_trajectory", JointTrajectory), qos=QOS)
    cmd = DataWriter(dp, Topic(dp, "rt/commands", Float64MultiArray), qos=QOS)
    time.sleep(1.5)  # discovery
    before = status(sock_path)

    def by_name(t, q, dq):
        order = [ROBOT_NAMES.index(n) for n in SHUFFLED]
        jt.write(trajectory(SHUFFLED, [(0.0, [q[i] for i in order], [dq[i] for i in order])]))

    t, sent_50 = streamed_path.paced(50, seconds, by_name)
    between = status(sock_path)
    t, sent_500 = streamed_path.paced(500, seconds, lambda t, q, dq: cmd.write(commands(q)), t0=t)
    last_q, _ = streamed_path.robot_at(t - 1.0 / 500)
    streamed = status(sock_path)
    # Refused, each for its own reason; none of them reaches the loop.
    outside = list(last_q)
    outside[2] = -0.95
    cmd.write(commands(outside))
    time.sleep(0.2)
    jt.write(trajectory(["hip", "thigh", "calf"], [(0.0, [0.0, 0.9, -1.6], [])]))
    time.sleep(0.2)
    cmd.write(commands([0.1, 0.8]))
    refused = wait_for(sock_path, lambda r: r["ros2"]["setpoints_refused"] >= 3, 10, "three refusals")
    time.sleep(1.0)
    after = status(sock_path)
    return {
        "sent": [sent_50, sent_500],
        "last_q": last_q,
        "before": before["status"]["loop_counters"]["setpoints"],
        "between": {"ros2": between["ros2"], "legs": [l["source"] for l in between["status"]["legs"]]},
        "streamed": {"ros2": streamed["ros2"], "setpoints": streamed["status"]["loop_counters"]["setpoints"]},
        "refused": refused["ros2"],
        "after": {"state": after["status"]["state"], "legs": after["status"]["legs"],
                  "ros2": after["ros2"], "setpoints": after["status"]["loop_counters"]["setpoints"],
                  "latency": after["status"]["timing"]["setpoint_to_command"]},
    }


def main():
    if len(sys.argv) != 7 or sys.argv[1] not in ("out", "in"):
        print(__doc__, file=sys.stderr)
        return 2
    mode, a1legd, config, sock_path, domain, seconds = sys.argv[1:]
    interfaces = loopback_up()
    daemon = subprocess.Popen([a1legd, "--config", config], stdin=subprocess.DEVNULL)
    try:
        wait_for(sock_path, lambda r: r["status"]["state"] == "run", 60, "run")
        dp = DomainParticipant(int(domain))
        run = scenario_out if mode == "out" else scenario_in
        result = run(dp, sock_path, float(seconds))
        result["interfaces"] = interfaces
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            code = daemon.wait(timeout=20)
        except subprocess.TimeoutExpired:
            daemon.kill()
            code = "killed"
    result["daemon_exit"] = code
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
