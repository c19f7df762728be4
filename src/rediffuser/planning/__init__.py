"""Planners: turn observations (and goals) into plans using the trained models."""

from rediffuser.planning.base import Plan, Planner
from rediffuser.planning.controllers import maze2d_follow_actions
from rediffuser.planning.diffuser import DiffuserPlanner

__all__ = ["DiffuserPlanner", "Plan", "Planner", "maze2d_follow_actions"]
