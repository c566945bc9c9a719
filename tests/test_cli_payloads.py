"""The client commands send the payloads docs/protocol.md describes (angles: degrees on
the command line, radians on the wire)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from services.cli import build_parser, query_payload


def payload(*argv: str) -> tuple[str, Any]:
    a = build_parser().parse_args(list(argv))
    return a.queryable, query_payload(a)


def test_client_commands_build_their_payloads() -> None:
    assert payload("graph") == ("graph", None)
    assert payload("shape", "wedge", "--spacing", "1.5") == (
        "shape", {"shape": "wedge", "spacing": 1.5})
    assert payload("shape", "line", "--architecture", "global")[1]["architecture"] == "global"
    assert payload("split", "R3") == ("split", {"at": "R3"})
    q, p = payload("rejoin", "R3", "R1", "--range", "2", "--angle", "35")
    assert q == "rejoin" and p["sub_leader"] == "R3" and p["leader"] == "R1"
    assert p["range"] == 2.0 and math.isclose(p["angle"], math.radians(35))
    assert payload("leader", "R4", "R2")[1] == {"follower": "R4", "leader": "R2",
                                                "range": 2.0, "angle": 0.0}
    assert payload("remove", "R4") == ("remove", {"id": "R4"})
    assert payload("sim", "step", "--steps", "3") == ("sim", {"action": "step", "steps": 3})
    assert payload("sim") == ("sim", None)  # reads the clock
    assert payload("sim", "pause") == ("sim", {"action": "pause"})
    with pytest.raises(SystemExit, match="--steps goes with step"):
        payload("sim", "--steps", "3")


def test_split_gives_the_new_root_a_motion_of_its_own() -> None:
    assert payload("split", "R3", "--motion", "stationary")[1] == {
        "at": "R3", "motion": {"motion": "stationary"}}
    _, p = payload("split", "R3", "--motion", "circle", "--speed", "0.4", "--heading", "90",
                   "--radius", "3")
    assert p["motion"]["motion"] == "circle" and p["motion"]["speed"] == 0.4
    assert math.isclose(p["motion"]["heading"], math.pi / 2) and p["motion"]["radius"] == 3.0
    with pytest.raises(SystemExit, match="need --motion"):
        payload("split", "R3", "--speed", "1")
    _, p = payload("split", "R3", "--motion", "waypoints", "--waypoints", "1,2 3.5,-4",
                   "--loop")
    assert p["motion"] == {"motion": "waypoints", "waypoints": [[1.0, 2.0], [3.5, -4.0]],
                           "loop": True}
    with pytest.raises(SystemExit, match="needs --waypoints"):
        payload("split", "R3", "--motion", "waypoints")
    with pytest.raises(SystemExit, match="go with --motion waypoints"):
        payload("split", "R3", "--motion", "straight", "--loop")
    with pytest.raises(SystemExit, match="need --motion"):
        payload("split", "R3", "--waypoints", "1,2")
    with pytest.raises(SystemExit):  # not X,Y pairs
        payload("split", "R3", "--motion", "waypoints", "--waypoints", "1,2 3")
    with pytest.raises(SystemExit):
        payload("split", "R3", "--motion", "warp")


def test_shape_options_on_the_command_line() -> None:
    """Each shape option the library names can be given (angles in degrees), and only
    the ones given are sent: the coordinator keeps the defaults for the rest."""
    from formation_lib.shapes import SHAPE_OPTIONS

    flags = {"sides": ("4", 4), "cols": ("3", 3), "span": ("90", math.pi / 2),
             "angle": ("30", math.pi / 6)}
    assert {o for opts in SHAPE_OPTIONS.values() for o in opts} == set(flags)
    for name, (text, wire) in flags.items():
        _, p = payload("shape", "grid", f"--{name}", text)
        assert set(p) == {"shape", "spacing", name} and math.isclose(p[name], wire)
    _, p = payload("shape", "polygon", "--orientation", "-90", "--order", "R2, R1,R3")
    assert p["order"] == ["R2", "R1", "R3"] and math.isclose(p["orientation"], -math.pi / 2)
    with pytest.raises(SystemExit):
        payload("shape", "blob")


def test_changes_can_expect_a_version() -> None:
    for argv in (["shape", "line"], ["split", "R3"], ["remove", "R4"],
                 ["rejoin", "R3", "R1"], ["leader", "R4", "R2"], ["add", "R9", "R1"]):
        _, p = payload(*argv, "--expect-version", "7")
        assert p["expect_version"] == 7, argv
        assert "expect_version" not in payload(*argv)[1]
    with pytest.raises(SystemExit):  # a read has no version to expect
        payload("robots", "--expect-version", "7")


def test_graph_set_sends_the_file_as_read_and_expects_its_version(tmp_path: Path) -> None:
    """The file is what `formation graph` printed: its version becomes the change's
    expected version (a conflict if the graph moved on), and roots, which follow from A,
    are not sent."""
    read = {"version": 4, "ids": ["R1", "R2"], "A": [[0, 1], [0, 0]],
            "D": [[0, 2.5], [0, 0]], "Gamma": [[0, 0.3], [0, 0]], "roots": ["R1"]}
    f = tmp_path / "g.json"
    f.write_text(json.dumps(read))
    q, p = payload("graph", "--set", str(f))
    assert q == "graph" and p == {"ids": ["R1", "R2"], "A": [[0, 1], [0, 0]],
                                  "D": [[0, 2.5], [0, 0]], "Gamma": [[0, 0.3], [0, 0]],
                                  "expect_version": 4}
    assert "expect_version" not in payload("graph", "--set", str(f), "--force")[1]
    assert payload("graph", "--set", str(f), "--expect-version", "9")[1]["expect_version"] == 9
    assert payload("graph") == ("graph", None)
    f.write_text("[1, 2]")
    with pytest.raises(ValueError, match="a JSON object with ids, A, D and Gamma"):
        payload("graph", "--set", str(f))
    f.write_text("{ids: ")
    with pytest.raises(ValueError, match="not JSON"):
        payload("graph", "--set", str(f))


@pytest.mark.parametrize(("argv", "wire"), [
    (("rejoin", "R3", "R1", "--angle", "35"), math.radians(35)),
    (("rejoin", "R3", "R1", "--angle", "35deg"), math.radians(35)),
    (("rejoin", "R3", "R1", "--angle", "0.5rad"), 0.5),
    (("leader", "R4", "R2", "--angle", "-1.25 rad"), -1.25),
    (("shape", "wedge", "--angle", "1rad"), 1.0),
    (("split", "R3", "--motion", "straight", "--heading", "3.14159rad"), 3.14159),
])
def test_an_angle_can_name_its_unit(argv: tuple[str, ...], wire: float) -> None:
    """Angles on the command line are degrees, or radians when they end in ``rad``: what
    goes on the wire is radians either way."""
    _, p = payload(*argv)
    got = p["motion"]["heading"] if argv[0] == "split" else p["angle"]
    assert math.isclose(got, wire)


@pytest.mark.parametrize("text", ["nan", "infdeg", "45 degrees", "rad", "", "1e400"])
def test_an_angle_that_is_no_number_is_refused(text: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        payload("rejoin", "R3", "R1", "--angle", text)
    assert exc.value.code == 2
    assert "--angle" in capsys.readouterr().err


def test_a_pose_theta_is_radians_unless_it_says_deg() -> None:
    """``--pose X,Y,THETA``: THETA in radians as it always was (``FORMATION_POSE`` users),
    or in degrees when it ends in ``deg``."""
    a = build_parser().parse_args(["plan", "--pose", "5,-4,2.5", "--target", "1,1"])
    assert a.pose == [5.0, -4.0, 2.5]
    a = build_parser().parse_args(["plan", "--pose", "5,-4,90deg", "--target", "1,1"])
    assert a.pose[:2] == [5.0, -4.0] and math.isclose(a.pose[2], math.pi / 2)
    a = build_parser().parse_args(["robot", "--id", "r1", "--pose", "0,0,-45deg"])
    assert math.isclose(a.pose[2], -math.pi / 4)
