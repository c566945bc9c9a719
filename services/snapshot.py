"""The coordinator's state file (``--state``): written atomically, read back checked.

No Zenoh here: a :class:`StateStore` turns a :class:`Snapshot` into a file and back. A
crash leaves the previous snapshot or the new one, never half of one; a file that is not
a snapshot of this fleet is refused by name, and nothing of it is taken.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation_lib.errors import FormationError
from formation_lib.ids import id_problem

from .messages import check_depth

__all__ = ["Snapshot", "StateStore"]


@dataclass(frozen=True, kw_only=True)
class Snapshot:
    """What a restarted coordinator takes back.

    ``step``: the lockstep step (real time: steps taken). ``wall0``: the run's start,
    wall-clock s since the epoch (a restored real-time run keeps its clock).
    ``removed``/``asked_out``: robots taken out of the graph, and those removed on
    request (they stay out until added). ``director``: :meth:`Director.snapshot`.
    """

    fleet: str
    clock: str
    step: int
    wall0: float
    removed: list[str]
    asked_out: list[str]
    director: dict[str, Any]


def _ids(snap: dict[str, Any], name: str) -> list[str]:
    v = snap.get(name, [])
    if not isinstance(v, list) or any(id_problem(r) for r in v):
        raise ValueError(f"{name} must list robot ids, got {v!r:.100}")
    return list(v)


class StateStore:
    """A snapshot file at ``path`` for fleet ``fleet``."""

    def __init__(self, path: str | Path, fleet: str) -> None:
        self.path = Path(path)
        self.fleet = fleet

    def exists(self) -> bool:
        return self.path.exists()

    def load(self) -> Snapshot:
        """The snapshot in the file; :class:`FormationError` naming the file and what is
        wrong with it when it is not one of this fleet (the Director's part is checked
        when the Director takes it: refuse it with :meth:`refused`)."""
        try:
            snap = json.loads(self.path.read_text())
            check_depth(snap, "the state file")
            if not isinstance(snap, dict):
                raise ValueError(f"not a JSON object: {type(snap).__name__}")
            if snap.get("fleet") != self.fleet:
                raise FormationError("snapshot of another fleet", [
                    f"{self.path} holds fleet {snap.get('fleet')!r}, not {self.fleet!r}"])
            director = snap["director"]
            if not isinstance(director, dict):
                raise ValueError(f"director must be an object, got {director!r:.100}")
            wall0 = float(snap["wall0"])
            return Snapshot(fleet=self.fleet, clock=str(snap.get("clock")),
                            step=int(snap["step"]), wall0=wall0,
                            removed=_ids(snap, "removed"), asked_out=_ids(snap, "asked_out"),
                            director=director)
        except RecursionError:
            raise self.refused("nested too deep to be a state file") from None
        except (OSError, ValueError, KeyError, TypeError, AttributeError,
                OverflowError) as exc:
            raise self.refused(str(exc)) from None

    def refused(self, why: object) -> FormationError:
        """The error that refuses this file, for ``why``."""
        return FormationError("cannot restore the coordinator", [f"{self.path}: {why}"])

    def save(self, snap: Snapshot) -> None:
        """Write ``snap`` atomically (temp file, fsync, rename). Raises :class:`OSError`
        when it cannot (the previous snapshot stays)."""
        body = {"fleet": snap.fleet, "clock": snap.clock, "step": snap.step,
                "wall0": snap.wall0, "removed": sorted(snap.removed),
                "asked_out": sorted(snap.asked_out), "director": snap.director}
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w") as fh:
            json.dump(body, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
