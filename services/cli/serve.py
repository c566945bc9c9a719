"""The services: router, robot, coordinator, logger, and the demo that runs them all."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from formation_lib.shapes import SHAPES
from formation_lib.spec import DT
from services.config import Clock, CoordinatorConfig, RobotConfig

from .common import (
    _count,
    _given,
    _non_negative,
    _pose,
    _positive,
    _speed,
    _stop_signals,
    _turn_rate,
    add_log_args,
    add_ros2_args,
    examples,
    ros2_config,
)


def _cmd_router(args: argparse.Namespace) -> int:
    from services import router
    from services.zconf import zenoh_config

    # (a --config says where to listen; without one, the README's endpoint)
    listen = args.listen or ([] if args.config else ["tcp/127.0.0.1:7447"])
    cfg = zenoh_config("router", args.connect, listen, args.config, args.multicast)
    with _stop_signals() as stop:
        return router.main(cfg, stop=stop)


def _robot_spec(args: argparse.Namespace, rid: str, part: Any) -> Any:
    """Robot ``rid``: from the scenario's part (``part``, or None), else from the flags."""
    from formation_lib.spec import RobotSpec
    from formation_lib.tracking import TrackerParams

    spec = None if part is None else part.spec(rid)
    if spec is None:
        if args.pose is None:
            raise ValueError(f"robot {rid!r}: give --pose (or a --scenario that lists it)")
        return RobotSpec(id=rid, pose=tuple(args.pose), radius=args.radius,
                         tracker=TrackerParams(v_max=args.v_max, omega_max=args.omega_max,
                                               v_reverse=args.v_reverse))
    if args.pose is not None:
        return RobotSpec(id=spec.id, pose=tuple(args.pose), radius=spec.radius,
                         mass=spec.mass, tracker=spec.tracker)
    return spec


def _cmd_robot(args: argparse.Namespace) -> int:
    from formation_lib.ids import validate_id
    from formation_lib.scenario import load_robot
    from services import robot
    from services.zconf import from_args

    ids = [r for r in str(args.id).split(",") if r]
    if args.external and args.clock != "realtime":
        print(f"formation robot: {robot.EXTERNAL_REALTIME}", file=sys.stderr)
        return 2
    if args.clock == "lockstep" and (args.rate, args.timeout) != (None, None):
        # Lockstep robots step on the coordinator's ticks and wait for their leaders'
        # poses of the step before, however long: neither value would do anything.
        print("formation robot: --rate and --timeout go with --clock realtime (in lockstep "
              "the coordinator's ticks pace the run: see its --rtf)", file=sys.stderr)
        return 2
    try:
        if not ids:
            raise ValueError("give --id")
        if len(ids) > 1 and args.pose is not None:
            raise ValueError("--pose goes with one --id; several robots take theirs from "
                             "--scenario")
        for rid in ids:
            validate_id(rid)
        if len(set(ids)) != len(ids):
            raise ValueError(f"--id names a robot twice: {args.id}")
        # The robots' part of the scenario only (read once): no graph, no planner.
        part = load_robot(args.scenario) if args.scenario else None
        specs = [_robot_spec(args, rid, part) for rid in ids]
        if args.external and len(ids) != 1:
            raise ValueError("--external goes with one --id (a process per external robot)")
        ros2 = ros2_config(args, None if part is None else part.ros2)
    except ValueError as exc:
        print(f"formation robot: {exc}", file=sys.stderr)
        return 2
    world: dict[str, Any] = {} if part is None else {
        "avoidance": part.avoidance, "circles": part.circles, "segments": part.segments}
    dt = args.dt if args.dt is not None else DT if part is None else part.dt
    body: dict[str, Any] = {} if part is None else {"mode": part.mode,
                                                    "substeps": part.substeps}
    cfg = RobotConfig(clock=Clock(args.clock), dt=dt, **_given(args, "rate", "timeout"), **body)
    with _stop_signals() as stop:
        return robot.main(from_args(args), fleet=args.fleet, specs=specs, robot=cfg,
                          trace=args.trace, stop=stop, ros2=ros2, external=args.external,
                          **world)


def _cmd_coordinator(args: argparse.Namespace) -> int:
    from formation_lib.scenario import load_scenario, open_formation
    from services import coordinator
    from services.zconf import from_args

    rtf = args.rtf
    if args.clock == "realtime" and (args.relay or rtf is not None or args.paused):
        # Each paces, holds or feeds lockstep ticks, which a real-time run does not send.
        print("formation coordinator: --relay, --rtf and --paused go with --clock lockstep",
              file=sys.stderr)
        return 2
    if args.clock == "lockstep" and args.rate is not None:
        print("formation coordinator: --rate goes with --clock realtime (a lockstep run "
              "goes as fast as its robots answer, or at --rtf times real time)",
              file=sys.stderr)
        return 2
    try:
        if args.scenario:
            sc = load_scenario(args.scenario)
        else:
            # No scenario: an open formation that robots join; paced to real time.
            sc = open_formation(args.shape, args.spacing,
                                            architecture=args.architecture)
            rtf = 1.0 if rtf is None else rtf
        ros2 = ros2_config(args, sc.ros2)
    except ValueError as exc:
        print(f"formation coordinator: {exc}", file=sys.stderr)
        return 2
    on_status, line = None, None
    if args.log_level != "WARNING":  # (-q: no status line either)
        from services.progress import ProgressLine

        total = args.steps or sc.setup.steps
        line = ProgressLine(sys.stderr, None if sc.name == "open" else total, "steps")

        def on_status(st: dict[str, Any]) -> None:
            assert line is not None
            line.update(st["step"], f"t {st['t']:.1f} s | {st['alive']}/{st['members']} "
                        f"robots | graph v{st['version']}"
                        + ("" if st["running"] else " | paused"))
    try:
        with _stop_signals() as stop:
            cfg = CoordinatorConfig(clock=Clock(args.clock), **_given(args, "rate"),
                                    join_timeout=args.join_timeout, rtf=rtf,
                                    deadline=args.deadline, state=args.state,
                                    relay=args.relay, paused=args.paused)
            return coordinator.main(from_args(args), fleet=args.fleet, scenario=sc, config=cfg,
                                    steps=args.steps, stop=stop, on_status=on_status,
                                    ros2=ros2)
    finally:
        if line is not None:
            line.close()


def _cmd_logger(args: argparse.Namespace) -> int:
    from services import logger
    from services.zconf import from_args

    try:
        scene = None if args.no_scene else scene_of(args.scenario)
    except ValueError as exc:
        print(f"formation logger: {exc}", file=sys.stderr)
        return 2
    with _stop_signals() as stop:
        return logger.main(from_args(args), fleet=args.fleet, out=args.out, stop=stop,
                           scene=scene)


def _cmd_view(args: argparse.Namespace) -> int:
    from services import view
    from services.zconf import from_args

    try:
        scene = scene_of(args.scenario)
    except ValueError as exc:
        print(f"formation view: {exc}", file=sys.stderr)
        return 2
    with _stop_signals() as stop:
        return view.main(from_args(args), fleet=args.fleet, scene=scene, host=args.host,
                         port=args.port, stop=stop)


def _add_scene_scenario(p: argparse.ArgumentParser) -> None:
    """``--scenario``, for the commands that draw the scene (logger, view)."""
    p.add_argument("--scenario", default=os.environ.get("FORMATION_SCENARIO"),
                   help="draw the robots at this scenario's radii, and its obstacles "
                        "(FORMATION_SCENARIO)")


def scene_of(scenario: str | None) -> Any:
    """The scene of a fleet (services/scene.py): its robots' radii and its obstacles from
    ``scenario`` when one is given."""
    from formation_lib.scenario import load_robot
    from services.scene import Scene

    if scenario is None:
        return Scene()
    part = load_robot(scenario)
    return Scene(radii={r.id: r.radius for r in part.robots},
                 circles=[list(map(float, c)) for c in part.circles],
                 segments=[list(map(float, w)) for w in part.segments])


def _cmd_demo(args: argparse.Namespace) -> int:
    from services.demo import run_demo

    try:
        return run_demo(robots=args.robots, duration=args.duration, realtime=args.realtime,
                        out=args.out, kill_at=args.kill_at, hosts=args.hosts)
    except ValueError as exc:
        print(f"formation demo: {exc}", file=sys.stderr)
        return 2


def add_parsers(sub: Any) -> None:
    from services.zconf import add_zenoh_args

    p = sub.add_parser(
        "router", help="a Zenoh router the fleet's services connect to",
        description="A Zenoh router: every service of a fleet connects to it as a client "
                    "(--mode client --connect ...). It belongs to no fleet: one router "
                    "carries any number of them.",
        epilog=examples("formation router --listen tcp/127.0.0.1:7447",
                        "formation router --config zenoh/router.json5"))
    add_zenoh_args(p, fleet=False)
    add_log_args(p)
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser(
        "robot", help="one robot process (or several robots sharing one)",
        description="A robot process: its body, its law, its pose on the wire; it follows "
                    "its leader's pose and the commands the coordinator sends it.",
        epilog=examples(
            "formation robot --id R1 --scenario examples/ex3_mobile_line_dp.toml "
            "--mode client --connect tcp/127.0.0.1:7447",
            "formation robot --id R1,R2,R3 --scenario examples/ex3_mobile_line_dp.toml "
            "--mode client --connect tcp/127.0.0.1:7447",
            "formation robot --id r5 --pose 0,0,90deg --clock realtime --mode client "
            "--connect tcp/127.0.0.1:7447",
            "formation robot --id tb3 --pose 0,0,0 --external --odom-topic /odom "
            "--cmd-vel-topic /cmd_vel --clock realtime --v-max 0.22 --omega-max 2.8rad"))
    add_zenoh_args(p)
    add_log_args(p)
    p.add_argument("--id", default=os.environ.get("FORMATION_ID"), required=
                   "FORMATION_ID" not in os.environ,
                   help="robot id; a comma-separated list hosts those robots in this process "
                   "on one session, each still its own component on the wire (FORMATION_ID)")
    # A string default goes through the type as a flag would: a bad FORMATION_POSE is an
    # error of this command, not a traceback of every command.
    p.add_argument("--pose", type=_pose, default=os.environ.get("FORMATION_POSE"),
                   help="start pose X,Y,THETA (m, m, rad; THETA may end in deg: 0,0,90deg); "
                        "default: FORMATION_POSE, else the scenario's")
    p.add_argument("--scenario", default=os.environ.get("FORMATION_SCENARIO"),
                   help="take pose and limits from this scenario's entry for --id "
                        "(FORMATION_SCENARIO)")
    p.add_argument("--clock", choices=[c.value for c in Clock], default=RobotConfig.clock.value,
                   help="lockstep: step on the coordinator's ticks; realtime: on its own "
                        "timer (the coordinator must run the same clock)")
    p.add_argument("--rate", type=_positive,
                   help=f"step rate, Hz (--clock realtime; default {RobotConfig.rate:g})")
    p.add_argument("--timeout", type=_positive,
                   help="a leader's pose older than this is not used, s (--clock realtime; "
                        f"default {RobotConfig.timeout:g})")
    p.add_argument("--dt", type=_positive,
                   help=f"step, s (default: the scenario's, else {DT:g})")
    p.add_argument("--trace", metavar="FILE",
                   help="when it ends, write the first robot's timeline to FILE: one "
                        "'event seq monotonic_ns' line per publish (pub), leader pose heard "
                        "(recv) and used (use), command received (cmd) and taken (take)")
    p.add_argument("--radius", type=_positive, default=0.25,
                   help="body radius, m (without --scenario)")
    p.add_argument("--v-max", type=_speed, default=1.0,
                   help="speed limit, m/s (without --scenario)")
    p.add_argument("--omega-max", type=_turn_rate, default="2rad",
                   help="turn-rate limit, deg/s, or rad/s ending in rad (without --scenario)")
    p.add_argument("--v-reverse", type=lambda s: _speed(s, zero=True), default=0.0,
                   help="fastest it may back up, m/s (without --scenario; default 0: it "
                   "stops where its law asks it to back up)")
    add_ros2_args(p, external=True)
    p.set_defaults(func=_cmd_robot)

    p = sub.add_parser(
        "coordinator", help="the coordinator: holds the graph, drives the clock",
        description="The coordinator: holds the formation graph behind queries, sends each "
                    "robot its command, watches who is alive, and in lockstep ticks the "
                    "clock once every robot's pose of the step is in.",
        epilog=examples(
            "formation coordinator --scenario examples/ex3_mobile_line_dp.toml --mode client "
            "--connect tcp/127.0.0.1:7447",
            "formation coordinator --shape wedge --spacing 2 --clock realtime --mode client "
            "--connect tcp/127.0.0.1:7447",
            "formation coordinator --scenario examples/ex3_mobile_line_dp.toml --rtf 1 "
            "--state runs/coord.json --mode client --connect tcp/127.0.0.1:7447"))
    add_zenoh_args(p)
    add_log_args(p)
    p.add_argument("--scenario", default=os.environ.get("FORMATION_SCENARIO"),
                   help="scenario file; without one, robots that join form --shape "
                        "(FORMATION_SCENARIO)")
    p.add_argument("--shape", default="column", choices=sorted(SHAPES),
                   help="shape of an open formation (without --scenario)")
    p.add_argument("--spacing", type=_positive, default=2.0,
                   help="spacing of an open formation, m")
    p.add_argument("--architecture", choices=["local", "global"], default="local",
                   help="open formation: each follows a neighbour (local) or the first "
                        "robot (global)")
    p.add_argument("--clock", choices=[c.value for c in Clock],
                   default=CoordinatorConfig.clock.value,
                   help="lockstep: tick the robots step by step (a run equals the "
                        "in-process engine); realtime: robots step on their own timers")
    p.add_argument("--rate", type=_positive,
                   help="the robots' real-time step rate, Hz (--clock realtime; default "
                        f"{CoordinatorConfig.rate:g})")
    p.add_argument("--steps", type=_count,
                   help="steps to run (default: the scenario's duration / dt)")
    p.add_argument("--join-timeout", type=_positive, default=CoordinatorConfig.join_timeout,
                   help="how long to wait for the scenario's robots, s (default %(default)g)")
    p.add_argument("--rtf", type=_positive, help="lockstep: pace to this real-time factor "
                   "(1 = real time; default: as fast as the robots answer)")
    p.add_argument("--deadline", type=_positive, default=CoordinatorConfig.deadline,
                   help="real time: a robot whose newest pose is older is hung and removed, "
                        "s (a stall of the coordinator itself past half of it is not counted; "
                        "default %(default)g)")
    p.add_argument("--state", default=os.environ.get("FORMATION_STATE"),
                   help="snapshot file: written on every change; a coordinator started "
                   "again with it carries on (FORMATION_STATE)")
    p.add_argument("--relay", action="store_true",
                   help="lockstep: each tick carries the leaders' poses of the step before, "
                   "so a robot takes one message a step instead of two (it drops its "
                   "subscription to its leader's key while the ticks carry that pose)")
    p.add_argument("--paused", action="store_true",
                   help="lockstep: once every robot has joined, wait at step 0 for "
                   "'formation sim start' or 'formation sim step'")
    add_ros2_args(p, external=False)
    p.set_defaults(func=_cmd_coordinator)

    p = sub.add_parser(
        "logger", help="record a fleet's traffic to MCAP",
        description="The logger: records every message of the fleet to an MCAP file "
                    "(open it in Foxglove; formation plot and compare read it).",
        epilog=examples("formation logger --mode client --connect tcp/127.0.0.1:7447 "
                        "--out run.mcap"))
    add_zenoh_args(p)
    add_log_args(p)
    p.add_argument("--out", default="run.mcap", help="the MCAP file to write")
    p.add_argument("--no-scene", action="store_true",
                   help="record the raw channels only, not the Foxglove scene drawn from "
                        "them (/tf, /scene, /trails/*, /log)")
    _add_scene_scenario(p)
    p.set_defaults(func=_cmd_logger)

    p = sub.add_parser(
        "view", help="watch a running fleet live in Foxglove (WebSocket on 127.0.0.1:8765)",
        description="A live view: the fleet's scene (robots, edges, slots, trails, events) "
                    "served over Foxglove's WebSocket protocol. In Foxglove or Lichtblick: "
                    "Open connection, ws://127.0.0.1:8765; docs/foxglove-layout.json "
                    "lays the panels out.",
        epilog=examples("formation view --mode client --connect tcp/127.0.0.1:7447",
                        "formation view --scenario examples/obstacle_field_20.toml "
                        "--port 8766 --mode client --connect tcp/127.0.0.1:7447"))
    add_zenoh_args(p)
    add_log_args(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address the WebSocket server listens on (0.0.0.0: every one)")
    p.add_argument("--port", type=int, default=8765, help="its port (0: any free one)")
    _add_scene_scenario(p)
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser(
        "demo", help="router, coordinator, logger and N robots as processes",
        description="The demo: a router, the coordinator, the logger and N robot processes "
                    "on this machine tell a story (a diamond formed, a column moving off "
                    "and turning, a line abreast, a robot killed and its follower "
                    "re-attached, a split and a rejoin) and check every phase holds.",
        epilog=examples("formation demo --out runs/demo",
                        "formation demo --robots 10 --out runs/demo10",
                        "formation demo --robots 40 --hosts 2 --out runs/demo40",
                        "formation demo --realtime --out runs/demo-rt"))
    p.add_argument("--robots", type=int, default=6,
                   help="robots, 4 to 200 (a process each), or to 10 000 with --hosts (past "
                   "6 the story is told slower, in proportion: a longer formation takes "
                   "longer to form)")
    p.add_argument("--hosts", type=int, default=0, metavar="H",
                   help="run the robots in H host processes (each robot still its own "
                        "component on the wire: keys, token, stats), the one the story "
                        "kills alone in its own; 0: a process per robot")
    p.add_argument("--duration", type=_positive,
                   help="simulated seconds, over which the whole story is told (default: "
                   "215, times robots/6 past 6 robots)")
    p.add_argument("--realtime", action="store_true",
                   help="robots on their own real-time clocks (20 Hz) instead of lockstep "
                        "ticks")
    p.add_argument("--kill-at", type=_non_negative, help="simulated s at which a robot is killed "
                   "(default: 56 %% of the duration, in the line abreast)")
    p.add_argument("--out", default="runs/demo",
                   help="directory for the recording, the figure, the summary and each "
                        "process's log")
    p.add_argument("--ros2", action="store_true",
                   help="the robots and the coordinator also publish ROS 2 topics on the "
                   "demo's Zenoh (rmw_zenoh keys, domain 0: docs/ros2.md)")
    p.set_defaults(func=_cmd_demo)
