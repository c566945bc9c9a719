"""The coordinator's state file as a store of its own (services/snapshot.py), without a
router: what it writes it reads back; a file it cannot take is refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from formation_lib.errors import FormationError
from services.snapshot import Snapshot, StateStore


def _snap(**kw: object) -> Snapshot:
    base: dict[str, object] = {"fleet": "f", "clock": "lockstep", "step": 41, "wall0": 1.7e9,
                               "removed": ["r2"], "asked_out": ["r7"],
                               "director": {"t": 2.05}}
    base.update(kw)
    return Snapshot(**base)  # type: ignore[arg-type]


def test_what_it_writes_it_reads_back(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "deep" / "state.json", "f")
    assert not store.exists()
    store.save(_snap())
    assert store.exists() and store.load() == _snap()
    assert not (tmp_path / "deep" / "state.json.tmp").exists()  # (renamed into place)


def test_a_snapshot_of_another_fleet_is_refused(tmp_path: Path) -> None:
    StateStore(tmp_path / "s.json", "other").save(_snap(fleet="other"))
    with pytest.raises(FormationError, match="cannot restore") as err:
        StateStore(tmp_path / "s.json", "f").load()
    assert "holds fleet 'other', not 'f'" in str(err.value.problems)


@pytest.mark.parametrize("text", ["", "[]", '{"fleet": "f"}', "[" * 5000,
                                  '{"fleet": "f", "step": 1, "wall0": 0, "director": 3}'])
def test_a_file_that_is_not_a_snapshot_is_refused_by_name(tmp_path: Path, text: str) -> None:
    path = tmp_path / "s.json"
    path.write_text(text)
    with pytest.raises(FormationError, match="cannot restore the coordinator") as err:
        StateStore(path, "f").load()
    assert str(path) in err.value.problems[0]


def test_a_write_that_fails_leaves_the_last_snapshot(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    store = StateStore(path, "f")
    store.save(_snap(step=1))
    (tmp_path / "s.json.tmp").mkdir()  # (the temp file cannot be opened)
    with pytest.raises(OSError):
        store.save(_snap(step=2))
    assert json.loads(path.read_text())["step"] == 1
