"""mmteleop: haptic, delay-tolerant teleoperation of a mobile manipulator.

Layers, importing downward only (see docs/architecture.md):
``model`` -> ``kinematics`` -> ``control`` -> ``channel``/``devices``/``sim`` ->
``runtime`` -> ``experiments``/``viz``/``cli``.
"""

from mmteleop.errors import MMTeleopError

__all__ = ["MMTeleopError", "__version__"]
__version__ = "0.1.0"
