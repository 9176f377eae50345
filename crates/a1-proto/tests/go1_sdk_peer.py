"""Peer for tests/go1_sdk.rs: the official Unitree Go1 SDK as the PC-side client.

Reads a JSON spec on stdin, sets the command it describes through the SDK, sends it to the
robot port on 127.0.0.1 (repeatedly, one command per loop) and polls the SDK for the state
answered. When the SDK has decoded a state whose tick is `expect_tick`, prints that state as
JSON (SDK field names) on a stdout line starting with `STATE_JSON ` and exits 0; exits 1 on
timeout.
"""

import argparse
import json
import sys
import time

import unitree_legged_sdk.robot_interface as sdk


def motor_state(m):
    return {
        "mode": m.mode,
        "q": m.q,
        "dq": m.dq,
        "ddq": m.ddq,
        "tauEst": m.tauEst,
        "q_raw": m.q_raw,
        "dq_raw": m.dq_raw,
        "ddq_raw": m.ddq_raw,
        "temperature": m.temperature,
        "reserve": list(m.reserve),
    }


def state_dict(s):
    imu = s.imu
    bms = s.bms
    return {
        "head": list(s.head),
        "levelFlag": s.levelFlag,
        "frameReserve": s.frameReserve,
        "SN": list(s.SN),
        "version": list(s.version),
        "bandWidth": s.bandWidth,
        "imu": {
            "quaternion": list(imu.quaternion),
            "gyroscope": list(imu.gyroscope),
            "accelerometer": list(imu.accelerometer),
            "rpy": list(imu.rpy),
            "temperature": imu.temperature,
        },
        "motorState": [motor_state(m) for m in s.motorState],
        "bms": {
            "version_h": bms.version_h,
            "version_l": bms.version_l,
            "bms_status": bms.bms_status,
            "SOC": bms.SOC,
            "current": bms.current,
            "cycle": bms.cycle,
            "BQ_NTC": list(bms.BQ_NTC),
            "MCU_NTC": list(bms.MCU_NTC),
            "cell_vol": list(bms.cell_vol),
        },
        "footForce": list(s.footForce),
        "footForceEst": list(s.footForceEst),
        "tick": s.tick,
        "wirelessRemote": list(s.wirelessRemote),
        "reserve": s.reserve,
        "crc": s.crc,
    }


def apply_spec(cmd, spec):
    # Members of the bound structs come back as copies: modify, then assign back.
    motors = cmd.motorCmd
    for m in spec["motors"]:
        mc = motors[m["index"]]
        mc.mode = m["mode"]
        mc.q = m["q"]
        mc.dq = m["dq"]
        mc.tau = m["tau"]
        mc.Kp = m["kp"]
        mc.Kd = m["kd"]
        mc.reserve = m["reserve"]
        motors[m["index"]] = mc
    cmd.motorCmd = motors
    cmd.SN = spec["sn"]
    cmd.version = spec["version"]
    cmd.bandWidth = spec["band_width"]
    bms = cmd.bms
    bms.off = spec["bms_off"]
    cmd.bms = bms
    cmd.wirelessRemote = spec["wireless_remote"]
    cmd.reserve = spec["reserve"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--local-port", type=int, required=True)
    ap.add_argument("--robot-port", type=int, required=True)
    args = ap.parse_args()
    spec = json.load(sys.stdin)

    udp = sdk.UDP(0xFF, args.local_port, "127.0.0.1", args.robot_port)
    cmd = sdk.LowCmd()
    state = sdk.LowState()
    udp.InitCmdData(cmd)
    cmd.levelFlag = 0xFF
    apply_spec(cmd, spec)
    udp.SetSend(cmd)

    deadline = time.monotonic() + spec["timeout_s"]
    while time.monotonic() < deadline:
        udp.Send()
        time.sleep(0.005)
        udp.Recv()
        udp.GetRecv(state)
        if state.tick == spec["expect_tick"]:
            # The SDK library prints to stdout too: mark our line.
            print("STATE_JSON " + json.dumps(state_dict(state)), flush=True)
            return 0
    print(
        f"go1_sdk_peer: no state with tick {spec['expect_tick']} decoded within "
        f"{spec['timeout_s']} s (last tick {state.tick})",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
