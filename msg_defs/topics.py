"""Topic names, frame ids and joint names of the graph contract (``docs/contract.md``).

Every node imports its names from here. Topic names are relative, so a namespace or a remap
moves the whole graph; ``/clock`` and ``/diagnostics`` are absolute by ROS convention.
"""
from __future__ import annotations

from enum import IntEnum

__all__ = [
    'JOINT_STATES', 'VELOCITY_COMMAND', 'DISTURBANCE_TORQUE', 'POSE_ESTIMATE', 'POSE_TRUE',
    'GOAL', 'CLOCK', 'DIAGNOSTICS', 'JOINT_NAME', 'FRAME_BASE', 'FRAME_RPM', 'TOPIC_TYPES',
    'QOS_DEPTH', 'ESTIMATE_STATE', 'EstimateState', 'MAGNET_POSE', 'STAGE_COMMAND',
    'POSE_ESTIMATE_WORLD', 'FRAME_WORLD',
]

JOINT_STATES = 'rpm/joint_states'
VELOCITY_COMMAND = 'rpm/velocity_command'
DISTURBANCE_TORQUE = 'rpm/disturbance_torque'
POSE_ESTIMATE = 'umd/pose_estimate'
POSE_TRUE = 'umd/pose_true'
GOAL = 'umd/goal'
#: Extension: the localizer's state, std_msgs/UInt8 with an :class:`EstimateState` code.
ESTIMATE_STATE = 'umd/estimate_state'
#: Extension (moving magnet): the magnet centre's pose in ``world``, geometry_msgs/PoseStamped,
#: from whatever carries the magnet (a stage, an arm); absent: the magnet is fixed at the origin.
MAGNET_POSE = 'rpm/pose'
#: Extension: the carrier's velocity set point in ``world``, geometry_msgs/TwistStamped.
STAGE_COMMAND = 'rpm/stage_command'
#: Extension: ``umd/pose_estimate`` expressed in ``world`` (the magnet's pose added).
POSE_ESTIMATE_WORLD = 'umd/pose_estimate_world'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

JOINT_NAME = 'rpm_joint'
FRAME_BASE = 'rpm_base'
FRAME_RPM = 'rpm'
#: the fixed frame in which a moving magnet's pose and the stage's commands are given; it
#: coincides with ``rpm_base`` while the magnet sits at its home (the origin)
FRAME_WORLD = 'world'

#: Topic name -> ROS type name (``pkg/msg/Type``), as stored in bags.
TOPIC_TYPES: dict[str, str] = {
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    VELOCITY_COMMAND: 'std_msgs/msg/Float64MultiArray',
    DISTURBANCE_TORQUE: 'geometry_msgs/msg/WrenchStamped',
    POSE_ESTIMATE: 'geometry_msgs/msg/PoseWithCovarianceStamped',
    POSE_TRUE: 'geometry_msgs/msg/PoseStamped',
    GOAL: 'geometry_msgs/msg/PointStamped',
    ESTIMATE_STATE: 'std_msgs/msg/UInt8',
    MAGNET_POSE: 'geometry_msgs/msg/PoseStamped',
    STAGE_COMMAND: 'geometry_msgs/msg/TwistStamped',
    POSE_ESTIMATE_WORLD: 'geometry_msgs/msg/PoseWithCovarianceStamped',
    CLOCK: 'rosgraph_msgs/msg/Clock',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}

#: Publisher history depth required by the contract (reliable, volatile, keep-last >= 100).
QOS_DEPTH = 100


class EstimateState(IntEnum):
    """Codes of ``umd/estimate_state`` (std_msgs/UInt8): may a controller drive on the estimate?

    Only ``COUPLED`` means yes. The localizer publishes the state when it changes and once a
    second, latched (transient local), so a controller started later learns it at once.
    """

    COUPLED = 0        #: the roller follows the field; the estimate is usable
    STEPPED_OUT = 1    #: the localizer saw a step-out; the position is uncertain
    STALLED = 2        #: the localizer's inputs stopped
    NO_ESTIMATE = 3    #: no valid estimate yet (warm-up)
    ACQUIRING = 4      #: the localizer searches: its hypotheses have not converged to one
    LOST = 5           #: the model stopped explaining the torque; re-acquiring
