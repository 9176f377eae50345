"""python -m a1sim: MuJoCo A1 legs (any set, the trunk welded) behind the Unitree low-level
UDP protocol."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from pathlib import Path

from . import truth as truth_file
from .leg import RobotSim
from .model import FRICTION_MODELS, LEGS, ModelError, parse_legs
from .server import STANDING_POSE, RobotServer, parse_listen, serve

DEFAULT_TRUTH = Path(__file__).resolve().parents[2] / "assets" / "truth" / "a1-2022.toml"


def _triple(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three numbers HIP,THIGH,CALF") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: expected three finite numbers HIP,THIGH,CALF")
    return values  # type: ignore[return-value]


def _legs(text: str) -> tuple[str, ...]:
    try:
        return parse_legs(text)
    except ModelError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number > 0")
    return v


def set_realtime_priority(priority: int) -> None:
    """SCHED_FIFO for this process; without the privilege it says so and runs on as it is."""
    if not 1 <= priority <= 99:
        raise ValueError(f"--rt-priority {priority}, expected 1..99")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        print(f"warning: no privilege for SCHED_FIFO priority {priority}; running without", file=sys.stderr)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m a1sim", description=__doc__)
    p.add_argument("--listen", default="127.0.0.1:8007", help="HOST:PORT to serve on (port 0: any free port)")
    p.add_argument("--robot", choices=("a1", "go1"), default="a1", help="wire variant")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    # All four by default, as mock-motor and the daemon's default configuration: a client
    # driving fewer legs meets the same robot from either emulator (the legs it leaves alone
    # hang under what it sends them, as on mock-motor).
    p.add_argument("--legs", "--leg", dest="legs", type=_legs, default=LEGS, metavar="all|FR,FL,RR,RL",
                   help="the simulated legs: all (the default), or names separated by commas "
                        "(--leg FR: that one leg); the others hold the standing pose")
    p.add_argument("--truth", type=Path, default=None, help=f"truth file (default {DEFAULT_TRUTH})")
    p.add_argument("--urdf", type=Path, default=None, help="use this URDF instead of the truth file's")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--stats-json", type=Path, default=None, help="write the counters here on exit")
    p.add_argument("--no-friction", action="store_true", help="viscous and dry friction off")
    p.add_argument("--no-limits", action="store_true", help="hard stops at the joint limits off")
    p.add_argument("--no-noise", action="store_true",
                   help="velocity and torque noise off (the velocity lag stays: it is no noise)")
    p.add_argument("--duration", type=_positive, default=None, help="exit after S wall-clock seconds")
    p.add_argument("--period-ms", type=_positive, default=1.0, help="control period, ms (lockstep: per command)")
    p.add_argument("--watchdog-ms", type=_positive, default=None,
                   help="realtime: brake after this long without a valid command (default off)")
    p.add_argument("--q0", type=_triple, default=STANDING_POSE,
                   help="initial joint position HIP,THIGH,CALF of every simulated leg, rad")
    p.add_argument("--rt-priority", type=int, default=None,
                   help="run under SCHED_FIFO at this priority (1..99; needs the privilege), so the "
                        "realtime clock keeps up on a busy machine")
    p.add_argument("--friction-model", choices=FRICTION_MODELS, default="frictionloss",
                   help="dry friction: MuJoCo's frictionloss constraint, or mock-motor's tanh law")
    p.add_argument("--implicit-damping", action="store_true",
                   help="MuJoCo's implicit joint damping (default: explicit, as mock-motor)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    path = args.truth or DEFAULT_TRUTH
    try:
        listen = parse_listen(args.listen)
        truth = truth_file.load(path)
        if args.urdf is not None:
            truth = dataclasses.replace(truth, urdf=args.urdf)
        if args.no_friction:
            truth = truth.without_friction()
        if args.no_limits:
            truth = truth.without_limits()
        if args.no_noise:
            truth = truth.without_noise()
        if args.rt_priority is not None:
            set_realtime_priority(args.rt_priority)
        sim = RobotSim(truth, args.legs, args.q0, args.seed, args.friction_model, args.implicit_damping)
        server = RobotServer(
            sim, args.robot, args.legs, args.clock, args.period_ms / 1000.0,
            None if args.watchdog_ms is None else args.watchdog_ms / 1000.0,
        )
        serve(server, listen, args.duration, args.stats_json, ready=lambda m: print(m, flush=True))
    except (truth_file.TruthError, ModelError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
