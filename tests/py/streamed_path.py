"""The path the streaming tests send: the daemon's default `[trajectory]` harmonic, started
softly as the daemon starts a configured path (its C2 fade-in of 0.2 s), so that a stream and
the same path from the configuration can be compared tick for tick.

`paced(hz, seconds, send)` calls `send(t, q, dq)` every 1/hz s on the monotonic clock with the
path's time t (from 0), the twelve positions and velocities (every leg the same path).
"""

import math
import time

OFFSET = (-0.1, 0.64, -1.7)
AMPLITUDE = (0.3, 1.0, -0.57)
FREQUENCY_HZ = (0.95, 0.66, 1.05)
FADE_IN_S = 0.2


def at(t):
    """Positions and velocities of one leg at the path's time t (s)."""
    if t >= FADE_IN_S:
        tau, rate = t - FADE_IN_S / 2, 1.0
    else:
        u = max(t, 0.0) / FADE_IN_S
        tau = FADE_IN_S * (u**3 - 0.5 * u**4)
        rate = 3 * u * u - 2 * u**3
    q, dq = [], []
    for off, amp, f in zip(OFFSET, AMPLITUDE, FREQUENCY_HZ):
        w = 2 * math.pi * f
        q.append(off + amp * math.sin(w * tau))
        dq.append(amp * w * math.cos(w * tau) * rate)
    return q, dq


def robot_at(t):
    """The twelve joints (FR, FL, RR, RL; hip, thigh, calf each) at t."""
    q, dq = at(t)
    return q * 4, dq * 4


def paced(hz, seconds, send, t0=0.0):
    """Sends the path from its time t0 for `seconds` at `hz`, on absolute deadlines; returns
    the path time after the last point and the number sent."""
    period = 1.0 / hz
    start = time.monotonic()
    n = int(round(seconds * hz))
    for k in range(n):
        deadline = start + k * period
        pause = deadline - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        t = t0 + k * period
        q, dq = robot_at(t)
        send(t, q, dq)
    # The next segment starts a period after the last point, as the stream would go on.
    pause = start + n * period - time.monotonic()
    if pause > 0:
        time.sleep(pause)
    return t0 + n * period, n
