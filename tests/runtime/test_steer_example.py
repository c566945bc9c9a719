"""examples/steer.py drives a live lockstep fleet: each change lands and settles, and the
robots' own poses agree with the graph at the end."""

from __future__ import annotations

import importlib.util
import math
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from formation_lib.graph import FormationGraph
from formation_lib.metrics import edge_errors
from formation_lib.scenario import load_scenario
from services.client import ask
from services.zconf import zenoh_config

from .zfix import fleet, hub

ROOT = Path(__file__).resolve().parents[2]
FLEET = "steer"


def _example() -> Any:
    spec = importlib.util.spec_from_file_location("steer", ROOT / "examples" / "steer.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (dataclasses look their module up there)
    spec.loader.exec_module(mod)
    return mod


def test_steer_reshapes_splits_and_rejoins_a_live_fleet() -> None:
    steer = _example()
    sc = load_scenario(ROOT / "examples" / "ex3_mobile_line_dp.toml")
    lines: list[str] = []
    # Paused at the start: the example has to start the clock itself.
    with hub() as h, fleet(h, sc, FLEET, paused=True) as (coord, nodes, stop):
        th = threading.Thread(target=coord.run, args=(stop, 1_000_000), daemon=True)
        th.start()
        try:
            before = ask(h.open(), FLEET, "graph", timeout=20)
            res = steer.main(zenoh_config("peer", connect=[h.endpoint]), FLEET,
                             shape="column", spacing=2.0, tol_range=0.05,
                             tol_angle=math.radians(3.0), timeout=60.0, say=lines.append)
            client = h.open()
            g = ask(client, FLEET, "graph")
            robots = ask(client, FLEET, "robots")
        finally:
            stop.set()
            th.join(timeout=10)

    assert [s.change for s in res] == ["shape column", "split R4", "rejoin R4 R3"]
    for s in res:
        assert s.t_settled is not None, (s, lines)
        assert s.range_error <= 0.05 and s.angle_error <= math.radians(3.0), s
    # Stopped for 10 s while the others drove on at 0.5 m/s, R4 had ground to make up.
    rejoin = res[2]
    assert rejoin.t_settled is not None and rejoin.t_change is not None
    assert rejoin.t_settled - rejoin.t_change > 2.0, rejoin
    versions = [s.version for s in res]
    assert versions == sorted(versions) and versions[0] > before["version"]
    assert g["version"] == versions[-1]
    assert len(lines) == 1 + len(res) and lines[0].startswith(f"{FLEET}: graph version")

    # The rejoin put R4 back where the reshape had it: the graph is the reshaped column.
    want = FormationGraph.from_shape(g["ids"], "column", spacing=2.0,
                                     architecture=sc.setup.graph.architecture)
    np.testing.assert_array_equal(np.asarray(g["A"]), want.to_matrices()[1])
    np.testing.assert_allclose(np.asarray(g["D"]), want.to_matrices()[2], atol=1e-9)
    np.testing.assert_allclose(np.asarray(g["Gamma"]), want.to_matrices()[3], atol=1e-9)
    # And the robots' last poses (as they report them) keep it.
    P = np.array([robots[r]["pose"] for r in g["ids"]], dtype=float)
    errs = edge_errors(FormationGraph.from_dict(g), g["ids"], P)
    assert max(abs(e[0]) for e in errs.values()) < 0.1, errs
