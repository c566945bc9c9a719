"""The tracker's limits and the `formation plan` command."""

import json
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formation_lib import ParameterError, TrackerParams, track


def test_tracker_saturates_and_brakes_on_bad_command() -> None:
    p = TrackerParams(v_max=1.0, omega_max=0.5, k_theta=2.0, a_max=0.5)
    v, w = track([0.0, 0.0, 0.0], [2.0, -1.0, np.nan], [0.1, -3.0, 0.0], p)
    assert_allclose(v, [1.0, 0.0, 0.0])
    assert_allclose(w, [0.2, -0.5, 0.0])
    v, _ = track(0.0, 1.0, 0.0, p, v_prev=0.2, dt=0.1)
    assert_allclose(v, 0.25)  # a_max * dt above the previous speed
    with pytest.raises(ParameterError, match="omega_max"):
        TrackerParams(omega_max=-1.0)


def test_plan_command_prints_the_plan_and_rejects_bad_input() -> None:
    out = subprocess.run([sys.executable, "-m", "services.cli", "plan", "--pose", "5,-4,2.5",
                          "--target", "1,1", "--heading", "-45"], capture_output=True,
                         text=True, check=True)
    plan = json.loads(out.stdout)
    assert_allclose(plan["excursion"], 1.0, atol=1e-9)
    leg = plan["legs"][0]  # (the speed: m s, capped by the schedule at v_cap < v_max)
    assert min(leg["m"] * leg["s_max"], leg["v_cap"]) < 1.0 and leg["v_cap"] < 1.0
    bad = subprocess.run([sys.executable, "-m", "services.cli", "plan", "--pose", "nan,0,0",
                          "--target", "1,1"], capture_output=True, text=True)
    assert bad.returncode == 2 and "finite" in bad.stderr
