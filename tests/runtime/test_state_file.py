"""A coordinator's state file: what it saved it takes back; a broken one is refused by
name at start (the process exits with that message), never a traceback."""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any, cast

import pytest

from formation_lib.errors import FormationError
from services.config import Clock, CoordinatorConfig
from services.coordinator import Coordinator, open_formation

from .zfix import hub

FLEET = "sf"


def _coordinator(h: object, path: Path) -> Coordinator:
    return Coordinator(h.open(), FLEET, open_formation("column", 1.5),  # type: ignore[attr-defined]
                       config=CoordinatorConfig(clock=Clock.REALTIME, state=path))


def test_what_it_saved_it_takes_back(tmp_path: Path) -> None:
    path = tmp_path / "coordinator.json"
    with hub() as h:
        a = _coordinator(h, path)
        a.step = 41
        a.save()
        a.roster.ask_out("r7")  # removed on request: stays out after a restart too
        a.save()
        b = _coordinator(h, path)
        assert b.restored and b.step == 41
        assert b.director.graph.to_dict() == a.director.graph.to_dict()
        assert b.roster.asked_out() == ["r7"]


def _good(tmp_path: Path) -> dict[str, object]:
    path = tmp_path / "good.json"
    with hub() as h:
        _coordinator(h, path).save()
    snap: dict[str, object] = json.loads(path.read_text())
    return snap


@pytest.mark.parametrize("edit", [
    "[1, 2]", '"x"', "{", "{}",
    {"director": 3}, {"step": "many"}, {"wall0": 10**400}, {"removed": 5},
    {"removed": ["R1", "a/*"]}, {"asked_out": "R1"}, {"asked_out": ["**"]},
    {"director": {"graph": {"ids": [], "A": [], "D": [], "Gamma": []}}},
    {"director": "motions", "value": 7}, {"director": "t", "value": float("nan")},
    '{"fleet": "sf", "step": ' + "[" * 10_000 + "]" * 10_000 + "}",
    {"director": "motions", "value": {"r1": functools.reduce(lambda v, _: [v], range(35),
                                                              cast(Any, 1))}},
], ids=["list", "string", "cut", "empty", "director", "step", "wall0", "removed",
        "removed-ids", "asked-out", "asked-out-ids",
        "director-partial", "motions", "t", "nested-10000", "nested-35"])
def test_a_broken_state_file_is_refused_by_name(tmp_path: Path, edit: object) -> None:
    path = tmp_path / "coordinator.json"
    if isinstance(edit, str):
        path.write_text(edit)
    else:
        snap = _good(tmp_path)
        assert isinstance(edit, dict)
        if "value" in edit:  # a field inside the director's snapshot
            director = snap["director"]
            assert isinstance(director, dict)
            director[edit["director"]] = edit["value"]
        else:
            snap.update(edit)
        # (10**400 written as JSON digits, nan as NaN: both parse)
        path.write_text(json.dumps(snap))
    with hub() as h, pytest.raises(FormationError, match="cannot restore the coordinator"):
        _coordinator(h, path)


def _service(state: Path) -> int:
    """``formation coordinator --state STATE`` as the process runs it, in this one."""
    from services import coordinator
    from services.zconf import zenoh_config

    with hub() as h:
        return coordinator.main(zenoh_config("peer", connect=[h.endpoint]), fleet=FLEET,
                                scenario=open_formation("column", 1.5),
                                config=CoordinatorConfig(clock=Clock.REALTIME, state=state))


def test_the_service_exits_2_with_the_message(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:

    path = tmp_path / "coordinator.json"
    path.write_text("[1, 2]")
    assert _service(path) == 2
    err = capsys.readouterr().err
    assert "formation coordinator: cannot restore the coordinator" in err and str(path) in err


def test_a_state_file_it_could_never_write_is_refused_before_the_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from services import coordinator

    blocker = tmp_path / "file"
    blocker.write_text("")
    for path, why in ((tmp_path, "is a directory"), (blocker / "c.json", "cannot write")):
        assert _service(path) == 2
        err = capsys.readouterr().err
        assert f"formation coordinator: --state {path}" in err and why in err
    # Missing directories are made (as the first save would), and no file is left.
    deep = tmp_path / "a" / "b" / "c.json"
    assert coordinator._state_problem(deep) is None and deep.parent.is_dir()
    assert list(deep.parent.iterdir()) == []


def test_a_save_that_fails_mid_run_is_counted_and_the_run_goes_on(tmp_path: Path) -> None:
    """A full disk, say: the coordinator keeps running, the last snapshot written stays
    the one a restart takes back, and the failures are counted (sim's `dropped`)."""
    path = tmp_path / "d" / "coordinator.json"
    with hub() as h:
        c = _coordinator(h, path)
        c.step = 7
        c.save()
        kept = path.read_text()
        # The directory goes and a file takes its name: every later write fails.
        path.unlink()
        path.parent.rmdir()
        path.parent.write_text("")
        c.step = 8
        c.save()
        c.save()
        assert c.dropped["state_not_saved"] == 2
        assert c.sim()["dropped"]["state_not_saved"] == 2
        path.parent.unlink()
        path.parent.mkdir()
        path.write_text(kept)
        assert _coordinator(h, path).step == 7
