"""An independent Foxglove WebSocket client for a1legd's live view, written from the protocol
description (https://github.com/foxglove/ws-protocol) with the `websockets` and `protobuf`
packages from PyPI. It prints one JSON object for live_view.rs to check.

  observe: negotiate `foxglove.sdk.v1`, subscribe to every channel, and for SECONDS record
           the advertised channels, how many /state messages arrived against the ticks they
           span, /state and /tf pairs of the same log time (the joint angles and the foot
           point composed from the transforms), the URDF from /robot_description and the
           last estimate errors from /estimates.
  stall:   subscribe to every channel, then read nothing for SECONDS (the library's receive
           queue is one message, so the TCP window fills and the server's backlog with it).

Usage: python live_client.py observe|stall URL SECONDS
"""

import asyncio
import base64
import json
import struct
import sys
import time

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01


def frame_transforms_class(schema_b64):
    """The FrameTransforms message class built from the advertised FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.FrameTransforms"))


def quat_rotate(q, v):
    """Rotates v by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    # t = 2 q_vec x v; v' = v + w t + q_vec x t
    tx = 2 * (y * v[2] - z * v[1])
    ty = 2 * (z * v[0] - x * v[2])
    tz = 2 * (x * v[1] - y * v[0])
    return [
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    ]


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]


def compose(transforms):
    """Origin of the last child in the first parent's frame, following the chain in order."""
    rot = [0.0, 0.0, 0.0, 1.0]
    pos = [0.0, 0.0, 0.0]
    chain = []
    for t in transforms:
        chain.append([t.parent_frame_id, t.child_frame_id])
        step = quat_rotate(rot, [t.translation.x, t.translation.y, t.translation.z])
        pos = [p + s for p, s in zip(pos, step)]
        rot = quat_mul(rot, [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w])
    return pos, chain


async def connect(url):
    ws = await websockets.connect(
        url, subprotocols=[SUBPROTOCOL], max_size=None, max_queue=1, open_timeout=10
    )
    server_info = None
    channels = {}
    deadline = time.monotonic() + 10
    # serverInfo first, then one advertise with every channel.
    while time.monotonic() < deadline and (server_info is None or len(channels) < 7):
        raw = await asyncio.wait_for(ws.recv(), timeout=10)
        if isinstance(raw, bytes):
            continue
        msg = json.loads(raw)
        if msg.get("op") == "serverInfo":
            server_info = msg
        elif msg.get("op") == "advertise":
            for c in msg["channels"]:
                channels[c["id"]] = c
    subs = [{"id": i, "channelId": cid} for i, cid in enumerate(sorted(channels), start=1)]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    by_sub = {s["id"]: channels[s["channelId"]] for s in subs}
    return ws, server_info, channels, by_sub


async def observe(url, seconds):
    ws, server_info, channels, by_sub = await connect(url)
    tf_class = None
    for c in channels.values():
        if c["topic"] == "/tf":
            tf_class = frame_transforms_class(c["schema"])
    states = {}
    feet = {}
    ticks = []
    counts = {}
    urdf = None
    estimate_errors = []
    estimate_counts = set()
    problems = []
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        try:
            raw = await asyncio.wait_for(ws.recv(), timeout=5)
        except asyncio.TimeoutError:
            problems.append("no message for 5 s")
            break
        if not isinstance(raw, bytes) or raw[0] != OP_MESSAGE_DATA:
            continue
        sub_id, log_time = struct.unpack_from("<IQ", raw, 1)
        payload = raw[13:]
        topic = by_sub[sub_id]["topic"]
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "/state":
            body = json.loads(payload)
            ticks.append(body["tick"])
            states[(log_time, body.get("leg", "FR"))] = body["q"]
        elif topic == "/tf":
            msg = tf_class.FromString(payload)
            pos, chain = compose(msg.transforms)
            stamp = msg.transforms[0].timestamp
            leg = chain[-1][1].split("_")[0] if chain else "?"
            feet[(log_time, leg)] = {
                "foot": pos,
                "chain": chain,
                "stamp_ns": stamp.seconds * 1_000_000_000 + stamp.nanos,
            }
        elif topic == "/robot_description":
            urdf = json.loads(payload)["data"]
        elif topic == "/estimates":
            body = json.loads(payload)
            estimate_errors.append(body["estimate_error"])
            estimate_counts.add(len(body["estimates"]))
    await ws.close()
    # /tf and /state of the same log time and leg; the first few of each leg.
    pairs = []
    per_leg = {}
    for key in sorted(feet):
        if key in states and per_leg.get(key[1], 0) < 8:
            per_leg[key[1]] = per_leg.get(key[1], 0) + 1
            pairs.append({"log_time": key[0], "leg": key[1], "q": states[key], **feet[key]})
    return {
        "subprotocol": ws.subprotocol,
        "server_info": server_info,
        "channels": [
            {
                "topic": c["topic"],
                "encoding": c["encoding"],
                "schemaName": c["schemaName"],
                "schemaEncoding": c.get("schemaEncoding"),
                "schema": c["schema"],
            }
            for c in channels.values()
        ],
        "counts": counts,
        "state_messages": len(ticks),
        "first_tick": min(ticks) if ticks else None,
        "last_tick": max(ticks) if ticks else None,
        "distinct_ticks": len(set(ticks)),
        "pairs": pairs,
        "pair_count": len(pairs),
        "state_legs": sorted({leg for (_, leg) in states}),
        "urdf": urdf,
        "estimate_errors": estimate_errors[-5:],
        "estimate_counts": sorted(estimate_counts),
        "problems": problems,
    }


async def stall(url, seconds):
    ws, _, channels, _ = await connect(url)
    await asyncio.sleep(seconds)
    # The connection may have been dropped by the server meanwhile; either is fine.
    state = ws.state.name
    try:
        await asyncio.wait_for(ws.close(), timeout=5)
    except Exception:  # noqa: BLE001 - closing a dropped connection may fail any way
        pass
    return {"subscribed": len(channels), "state_after_stall": state}


def main():
    if len(sys.argv) != 4 or sys.argv[1] not in ("observe", "stall"):
        print(__doc__, file=sys.stderr)
        return 2
    mode, url, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    run = observe if mode == "observe" else stall
    print(json.dumps(asyncio.run(run(url, seconds))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
