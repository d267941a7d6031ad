"""Kinematics of the slave mobile manipulator and the master Phantom Omni (layer 2).

Pure functions on numpy arrays; no state, no I/O. Thesis chapter 3 and section 4.1.2.
"""

from mmteleop.kinematics.manipulability import MEASURES
from mmteleop.kinematics.mobile_manipulator import (
    ELBOW_INDEX,
    MobileManipulator,
    check_vector,
    nonholonomic_dM_dphi,
    nonholonomic_M,
)
from mmteleop.kinematics.omni import omni_pose, omni_position, omni_rotation

__all__ = [
    "ELBOW_INDEX",
    "MEASURES",
    "MobileManipulator",
    "check_vector",
    "nonholonomic_M",
    "nonholonomic_dM_dphi",
    "omni_pose",
    "omni_position",
    "omni_rotation",
]
