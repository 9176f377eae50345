"""Streams the test path (streamed_path.py) to a daemon's local setpoint socket with the
repository's Python client, in segments that continue the same path without a pause, then
prints one JSON object: the points sent per segment, the path time reached and the last
positions sent.

Usage: python stream_client.py SOCKET HZ:SECONDS[:v] [HZ:SECONDS[:v] ...]
  (`:v` sends the velocities too)
"""

import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "clients", "python"))

import streamed_path  # noqa: E402
from a1legd_setpoints import SetpointClient  # noqa: E402


def main():
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    sock, segments = sys.argv[1], sys.argv[2:]
    t, sent = 0.0, []
    with SetpointClient(sock) as client:
        for segment in segments:
            hz, seconds, *flags = segment.split(":")
            if "v" in flags:
                send = lambda t, q, dq: client.send(q, dq=dq)  # noqa: E731
            else:
                send = lambda t, q, dq: client.send(q)  # noqa: E731
            t, n = streamed_path.paced(float(hz), float(seconds), send, t)
            sent.append(n)
            last_hz = float(hz)
    last_q, _ = streamed_path.robot_at(t - 1.0 / last_hz)
    print(json.dumps({"sent": sent, "t": t, "last_q": last_q}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
