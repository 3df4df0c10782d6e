"""Robot models: rigid-body terms M, C, g and rigid-tip kinematics p, J, Jdot."""

from .base import RobotModel, effort_limit
from .cartesian import CartesianRobot
from .planar import PlanarTwoLink

__all__ = ["RobotModel", "PlanarTwoLink", "CartesianRobot", "effort_limit"]
