"""Streams the test path (streamed_path.py) to a daemon's local setpoint socket with the
repository's Python client, in segments that continue the same path without a pause, then
prints one JSON object: the points sent per segment, the path time reached and the last
positions sent.

Usage: python stream_client.py [--legs FR,RL] SOCKET HZ:SECONDS[:v] [HZ:SECONDS[:v] ...]
  (`:v` sends the velocities too; --legs: only these legs, default all four)
"""

import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "clients", "python"))

import streamed_path  # noqa: E402
from a1legd_setpoints import LEGS, SetpointClient  # noqa: E402


def main():
    args = sys.argv[1:]
    legs = list(LEGS)
    if args[:1] == ["--legs"] and len(args) > 1:
        legs, args = args[1].split(","), args[2:]
    if len(args) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    sock, segments = args[0], args[1:]

    def part(values):
        return {leg: values[3 * LEGS.index(leg):3 * LEGS.index(leg) + 3] for leg in legs}

    t, sent = 0.0, []
    with SetpointClient(sock) as client:
        for segment in segments:
            hz, seconds, *flags = segment.split(":")
            if "v" in flags:
                send = lambda t, q, dq: client.send(part(q), dq=part(dq))  # noqa: E731
            else:
                send = lambda t, q, dq: client.send(part(q))  # noqa: E731
            t, n = streamed_path.paced(float(hz), float(seconds), send, t)
            sent.append(n)
            last_hz = float(hz)
    last_q, _ = streamed_path.robot_at(t - 1.0 / last_hz)
    print(json.dumps({"sent": sent, "t": t, "last_q": last_q}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
