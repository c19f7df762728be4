"""Planners: turn observations (and goals) into plans using the trained models."""

from rediffuser.planning.base import Plan, Planner
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import GuideOptions, PlannerOptions
from rediffuser.planning.policy import PolicyPlanner
from rediffuser.planning.rediffuser import ReDiffuserPlanner, load_rediffuser_planner
from rediffuser.planning.selection import SELECTIONS, make_selection

__all__ = [
    "SELECTIONS",
    "DiffuserPlanner",
    "GuideOptions",
    "Plan",
    "Planner",
    "PlannerOptions",
    "PolicyPlanner",
    "ReDiffuserPlanner",
    "load_rediffuser_planner",
    "make_selection",
]
