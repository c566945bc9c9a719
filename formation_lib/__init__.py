"""formation_lib: the pure library of *formation*.

Kinematics, the formation graph and the control laws of Belkhouche et al.,
*Robot formation modeling and control based on the relative kinematics
equations*. Pure: it never imports zenoh or msgpack (a test checks it); pymunk
is imported only by the simulation edge module.

Conventions (the full text is ``docs/conventions.md``):

* angles in radians, wrapped to (-pi, pi];
* a pose is ``(x, y, theta)``, a stack of poses an ``(N, 3)`` array;
* ``x_ij = x_i - x_j`` (eq. 2): ``s_ij, gamma_ij`` are the range and angle of the
  vector from robot j to robot i. In a leader-follower pair i is the leader and
  j the follower, so ``gamma_ij`` is the line of sight from the follower to its
  leader.
* every law outputs a commanded speed and heading ``(v_cmd, theta_cmd)``;
  :func:`track` turns them into the unicycle's ``(v, omega)``.
"""

from typing import TYPE_CHECKING

from .angles import angle_diff, wrap
from .approach import (
    direct_command,
    plan_direct,
    relative_command,
    relative_command_printed,
    slot_error,
    slot_point,
)
from .avoidance import AvoidanceParams, avoid, collision_cone
from .errors import FormationError, ParameterError
from .ids import validate_id
from .kinematics import (
    chord_velocity,
    polar,
    polar_rates,
    relative_geometry,
    relative_rates,
    unicycle_step,
)
from .lnf import (
    LNFExecutor,
    LNFLeg,
    LNFPlan,
    PlannerParams,
    lnf_command,
    lnf_constants,
    lnf_heading,
    plan_lnf,
    plan_lnf_many,
)
from .proportional import proportional_angle, proportional_angle_printed
from .pursuit import PursuitParams, deviated_pursuit
from .shapes import SHAPES, ShapeSpec, make_shape, shape_offsets
from .tracking import TrackerParams, track

__version__ = "0.1.0"

if TYPE_CHECKING:  # what the lazy names below resolve to, for type checkers and IDEs
    from .engine import Result, Setup, simulate
    from .graph import FormationGraph, validate_matrices
    from .plans import InitPlan, PlanStep, assign_slots, plan_initialization
    from .scenario import Scenario, load_scenario, parse_scenario

# The graph (networkx), the planner (scipy) and the engines load on first use: a robot
# process, which needs none of them, stays small and starts fast.
_LAZY = {"FormationGraph": "graph", "validate_matrices": "graph", "InitPlan": "plans",
         "PlanStep": "plans", "assign_slots": "plans", "plan_initialization": "plans",
         "Scenario": "scenario", "load_scenario": "scenario", "parse_scenario": "scenario",
         "Setup": "engine", "Result": "engine", "simulate": "engine"}


def __getattr__(name: str) -> object:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'formation_lib' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value

__all__ = [
    "SHAPES",
    "AvoidanceParams",
    "FormationError",
    "FormationGraph",
    "InitPlan",
    "LNFExecutor",
    "LNFLeg",
    "LNFPlan",
    "ParameterError",
    "PlanStep",
    "PlannerParams",
    "PursuitParams",
    "Result",
    "Scenario",
    "Setup",
    "ShapeSpec",
    "TrackerParams",
    "angle_diff",
    "assign_slots",
    "avoid",
    "chord_velocity",
    "collision_cone",
    "deviated_pursuit",
    "direct_command",
    "lnf_command",
    "lnf_constants",
    "lnf_heading",
    "load_scenario",
    "make_shape",
    "parse_scenario",
    "plan_direct",
    "plan_initialization",
    "plan_lnf",
    "plan_lnf_many",
    "polar",
    "polar_rates",
    "proportional_angle",
    "proportional_angle_printed",
    "relative_command",
    "relative_command_printed",
    "relative_geometry",
    "relative_rates",
    "shape_offsets",
    "simulate",
    "slot_error",
    "slot_point",
    "track",
    "unicycle_step",
    "validate_id",
    "validate_matrices",
    "wrap",
]
