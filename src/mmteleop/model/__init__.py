"""Robot and device parameters, loaded from data files (layer 1).

Nothing outside this package knows a link length. ``robot.toml`` is the one source;
:mod:`mmteleop.model.mjcf` and :mod:`mmteleop.model.urdf` generate the MuJoCo and
URDF descriptions from it.
"""

from mmteleop.model.robot import (
    ArmParams,
    BaseParams,
    DHRow,
    EEParams,
    OmniParams,
    RobotModel,
    default_model_path,
    load_robot,
    model_from_dict,
)

__all__ = [
    "ArmParams",
    "BaseParams",
    "DHRow",
    "EEParams",
    "OmniParams",
    "RobotModel",
    "default_model_path",
    "load_robot",
    "model_from_dict",
]
