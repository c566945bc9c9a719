"""formation_lib never imports the middleware (zenoh) or the wire codec (msgpack)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_formation_lib_does_not_import_zenoh_or_msgpack() -> None:
    code = (
        "import sys, formation_lib, formation_lib.engine, formation_lib.scenario\n"
        "import formation_lib.metrics, formation_lib.output, formation_lib.plans\n"
        "bad = [m for m in ('zenoh', 'msgpack') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"formation_lib imported {out.stdout.strip()}"


def test_a_robot_process_does_not_load_the_graph_planner_or_plots() -> None:
    # networkx, scipy and matplotlib are for the coordinator and the tools; a robot process
    # (services.robot + its part of a scenario) must start without them, and without the
    # ROS 2 code, which loads only with --ros2 or --external, and without numba (the
    # kernels are for fleets of thousands in one process).
    code = ("import sys; import services.cli, services.robot; "
            "from formation_lib.scenario import load_robot; "
            "part = load_robot('examples/obstacle_field_20.toml'); "
            "assert part.spec('R01') is not None and part.avoidance is not None; "
            "print(sorted(m for m in ('networkx', 'scipy', 'matplotlib', 'services.ros2', "
            "'rosbags', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
