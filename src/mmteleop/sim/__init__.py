"""The simulated robot (layer 4): plants behind one small interface.

``make_plant(config)`` gives a :class:`MujocoPlant` (rigid-body physics with the PI
velocity drives of (4.19) and a unicycle base) or a :class:`KinematicPlant`
(``q_dot = M(q) u``, for fast tests and sweeps). Both implement :class:`Plant`.
See docs/plant.md.
"""

from __future__ import annotations

from mmteleop.model import RobotModel
from mmteleop.sim.base import Plant, PlantDivergedError, PlantState
from mmteleop.sim.config import PlantConfig
from mmteleop.sim.kinematic_plant import KinematicPlant
from mmteleop.sim.mujoco_plant import MujocoPlant, build_mj_model


def make_plant(config: PlantConfig, robot_model: RobotModel | None = None) -> Plant:
    """Build the plant that ``config.kind`` names, at the robot's home pose.

    Args:
        config: Plant options.
        robot_model: Robot description (the packaged Seekur Jr + LWA3 by default).
    """
    if config.kind == "mujoco":
        return MujocoPlant(config, robot_model)
    return KinematicPlant(config, robot_model)


__all__ = [
    "KinematicPlant",
    "MujocoPlant",
    "Plant",
    "PlantConfig",
    "PlantDivergedError",
    "PlantState",
    "build_mj_model",
    "make_plant",
]
