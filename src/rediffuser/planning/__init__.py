"""Planners: turn observations (and goals) into plans using the trained models."""

from rediffuser.planning.base import Plan, Planner
from rediffuser.planning.controllers import maze2d_follow_actions
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.rediffuser import ReDiffuserPlanner, load_rediffuser_planner
from rediffuser.planning.selection import SELECTIONS, make_selection

__all__ = [
    "SELECTIONS",
    "DiffuserPlanner",
    "Plan",
    "Planner",
    "ReDiffuserPlanner",
    "load_rediffuser_planner",
    "make_selection",
    "maze2d_follow_actions",
]
