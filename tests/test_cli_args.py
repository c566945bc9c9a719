"""Command-line values a service could not run with are refused by argparse, by flag and
reason (exit 2), before any session opens or any file is made."""

from __future__ import annotations

from pathlib import Path

import pytest

from formation_lib.errors import FormationError
from formation_lib.scenario import open_formation
from services import keys
from services.cli import main

BAD = [
    (["robot", "--id", "r1", "--pose", "0,0,0", "--dt", "0"], "--dt: expected a finite number > 0"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--radius", "-1"], "--radius"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--rate", "nan"], "--rate"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--timeout", "-0.5"], "--timeout"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--v-max", "inf"], "--v-max"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--omega-max", "x"], "expected a number"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--v-max", "1e9"], "at most 1000 m/s"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--omega-max", "1e9rad"], "at most 1000 rad/s"),
    (["robot", "--id", "r1", "--pose", "1e308,0,0"], "within 1e+07 m of the origin"),
    (["plan", "--pose", "1,1,0", "--target", "0,1e300"], "within 1e+07 m of the origin"),
    (["plan", "--pose", "1,1,0", "--target", "0,0", "--v-max", "-1"], "--v-max"),
    (["coordinator", "--steps", "-5"], "--steps: expected a whole number >= 1"),
    (["coordinator", "--steps", "2.5"], "--steps: expected a whole number"),
    (["coordinator", "--shape", "blob"], "--shape: invalid choice"),
    (["coordinator", "--spacing", "nan"], "--spacing"),
    (["coordinator", "--rate", "0"], "--rate"),
    (["coordinator", "--rtf", "-1"], "--rtf"),
    (["coordinator", "--deadline", "0"], "--deadline"),
    (["coordinator", "--join-timeout", "-1"], "--join-timeout"),
    (["demo", "--kill-at", "-1"], "--kill-at: expected a finite number >= 0"),
    (["demo", "--duration", "0"], "--duration"),
    (["graph", "--timeout", "0"], "--timeout"),
    (["graph", "--fleet", "a/b"], "--fleet: bad fleet name 'a/b'"),
    (["logger", "--fleet", "**"], "--fleet: bad fleet name '**'"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--fleet", "x*"], "--fleet"),
]


@pytest.mark.parametrize(("argv", "why"), BAD, ids=[" ".join(a[:1] + a[-2:]) for a, _ in BAD])
def test_a_value_no_service_could_run_with_is_refused(argv: list[str], why: str,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert why in capsys.readouterr().err


def test_a_fleet_name_from_the_environment_is_checked_too(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("FORMATION_FLEET", "a/*")
    with pytest.raises(SystemExit):
        main(["graph"])
    assert "bad fleet name 'a/*'" in capsys.readouterr().err


def test_good_values_pass() -> None:
    from services.cli import build_parser

    a = build_parser().parse_args(["demo", "--kill-at", "0", "--duration", "30"])
    assert a.kill_at == 0.0 and a.duration == 30.0
    a = build_parser().parse_args(["robot", "--id", "r1", "--dt", "0.01", "--fleet", "f_1-b"])
    assert a.dt == 0.01 and a.fleet == "f_1-b"


def test_values_that_start_with_a_minus_sign_are_values() -> None:
    """A pose, a target or an angle with its unit can start with a minus sign; argparse
    alone took only plain negative numbers and refused these with "expected one
    argument" (the README's own ``--heading -45deg`` among them)."""
    import math

    from services.cli import build_parser

    p = build_parser()
    a = p.parse_args(["plan", "--pose", "-5,-4,-143deg", "--target", "-1,1", "--heading",
                      "-45deg", "--v-max", "1"])
    assert a.pose == pytest.approx([-5.0, -4.0, math.radians(-143)])
    assert a.target == [-1.0, 1.0] and a.heading == pytest.approx(math.radians(-45))
    a = p.parse_args(["robot", "--id", "r1", "--pose", "-.5,2,-1.5rad"])
    assert a.pose == [-0.5, 2.0, -1.5]
    a = p.parse_args(["leader", "R3", "R1", "--range", "2", "--angle", "-30deg"])
    assert a.angle == pytest.approx(math.radians(-30))
    a = p.parse_args(["split", "R3", "--motion", "waypoints", "--waypoints", "-3,2 4,-5"])
    assert a.waypoints == [[-3.0, 2.0], [4.0, -5.0]]
    a = p.parse_args(["leader", "R3", "R1", "--angle", "-30"])  # (as before)
    assert a.angle == pytest.approx(math.radians(-30))


def test_an_option_still_is_an_option_after_a_flag_that_needs_a_value(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["plan", "--pose", "--target", "1,1"])
    assert exc.value.code == 2
    assert "--pose: expected one argument" in capsys.readouterr().err


def test_fleet_keys_name_the_fleet_in_their_error() -> None:
    with pytest.raises(FormationError, match="invalid fleet name") as exc:
        keys.pose("a/b", "r1")
    assert exc.value.problems == ["bad fleet name 'a/b': fleet names match ^[A-Za-z0-9_-]{1,64}$"]
    with pytest.raises(FormationError, match="invalid robot id"):
        keys.pose("f", "a/b")


@pytest.mark.parametrize(("shape", "spacing", "arch", "why"), [
    ("blob", 2.0, "local", "unknown shape"), ("line", float("nan"), "local", "spacing"),
    ("line", 0.0, "global", "spacing"), ("line", 1.0, "star", "unknown architecture")])
def test_an_open_formation_it_could_not_lay_out_is_refused_at_once(
        shape: str, spacing: float, arch: str, why: str) -> None:
    with pytest.raises(FormationError, match=why):
        open_formation(shape, spacing, architecture=arch)


def test_the_logger_says_when_it_cannot_write_its_file(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["logger", "--out", str(blocker / "run.mcap")]) == 2
    assert f"formation logger: cannot write {blocker / 'run.mcap'}" in capsys.readouterr().err


def test_outputs_it_cannot_write_are_refused_before_the_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`formation run` is refused before it simulates, `plot` before it draws."""
    examples = Path(__file__).resolve().parents[1] / "examples"
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["run", str(examples / "ex1_line_init.toml"), "--out",
                 str(blocker / "runs"), "--quiet"]) == 2
    assert f"formation run: --out cannot write {blocker / 'runs'}" in capsys.readouterr().err
    assert main(["run", str(examples / "ex1_line_init.toml"), "--out", str(blocker),
                 "--quiet"]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert main(["acl", "--robots", "r1", "--credentials", str(tmp_path / "creds"),
                 "-o", str(blocker / "router.json5")]) == 2
    assert "formation acl: cannot write" in capsys.readouterr().err


def test_plot_to_a_place_it_cannot_write(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from services.logger import McapLog

    rec = tmp_path / "run.mcap"
    log = McapLog(rec)
    log.write("formation/f/robots/r1/pose", {"id": "r1", "seq": 0, "t": 0.0, "x": 0.0,
                                             "y": 0.0, "theta": 0.0}, "pose")
    log.close()
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["plot", str(rec), "-o", str(blocker / "x.png")]) == 2
    assert f"formation plot: -o cannot write {blocker / 'x.png'}" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["graph", "--connect", "nonsense", "--timeout", "1"],
                                  ["graph", "--config", "/no/such.json5", "--timeout", "1"]])
def test_a_zenoh_config_it_cannot_take_is_said_plainly(
        argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert "formation graph: zenoh: " in capsys.readouterr().err


@pytest.mark.parametrize("flag", [["--relay"], ["--rtf", "2"], ["--paused"]])
def test_lockstep_only_flags_with_a_real_time_coordinator(
        flag: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["coordinator", "--clock", "realtime", *flag]) == 2
    assert "--relay, --rtf and --paused go with --clock lockstep" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "why"), [
    (["robot", "--id", "r1", "--pose", "0,0,0", "--rate", "10"],
     "formation robot: --rate and --timeout go with --clock realtime"),
    (["robot", "--id", "r1", "--pose", "0,0,0", "--timeout", "2"],
     "formation robot: --rate and --timeout go with --clock realtime"),
    (["coordinator", "--rate", "50"], "formation coordinator: --rate goes with --clock realtime"),
])
def test_real_time_only_flags_in_lockstep(argv: list[str], why: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A lockstep run is paced by the coordinator's ticks: a rate or a leader timeout
    given to it would do nothing, and used to be taken without a word."""
    assert main(argv) == 2
    assert why in capsys.readouterr().err


def test_real_time_flags_keep_their_defaults() -> None:
    from services.cli import build_parser

    a = build_parser().parse_args(["robot", "--id", "r1", "--clock", "realtime",
                                   "--rate", "10", "--timeout", "2"])
    assert (a.rate, a.timeout) == (10.0, 2.0)
    a = build_parser().parse_args(["coordinator", "--clock", "realtime"])
    assert a.rate is None  # main() gives the service its default of 20 Hz


@pytest.mark.parametrize("pose", ["bad", "1,2", "1,2,3,4", "1,nan,0", "0,0,xdeg"])
def test_a_bad_pose_from_the_environment_is_an_error_of_the_robot_command_only(
        pose: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
        ) -> None:
    """``FORMATION_POSE`` is read for ``formation robot``; a bad one used to be a
    traceback of every command (it was parsed while the parser was built)."""
    from services.cli import build_parser

    monkeypatch.setenv("FORMATION_POSE", pose)
    assert build_parser().parse_args(["graph"]).queryable == "graph"
    with pytest.raises(SystemExit) as exc:
        main(["robot", "--id", "r1"])
    assert exc.value.code == 2
    assert "--pose" in capsys.readouterr().err
    monkeypatch.setenv("FORMATION_POSE", "1,2,90deg")
    assert build_parser().parse_args(["robot", "--id", "r1"]).pose[:2] == [1.0, 2.0]
