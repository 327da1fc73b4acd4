"""Topic names, frame ids and joint names of the graph contract (``shared/INTERFACE.md``).

Every node imports its names from here. Topic names are relative, so a namespace or a remap
moves the whole graph; ``/clock`` and ``/diagnostics`` are absolute by ROS convention.
"""
from __future__ import annotations

__all__ = [
    'JOINT_STATES', 'VELOCITY_COMMAND', 'DISTURBANCE_TORQUE', 'POSE_ESTIMATE', 'POSE_TRUE',
    'GOAL', 'CLOCK', 'DIAGNOSTICS', 'JOINT_NAME', 'FRAME_BASE', 'FRAME_RPM', 'TOPIC_TYPES',
    'QOS_DEPTH',
]

JOINT_STATES = 'rpm/joint_states'
VELOCITY_COMMAND = 'rpm/velocity_command'
DISTURBANCE_TORQUE = 'rpm/disturbance_torque'
POSE_ESTIMATE = 'umd/pose_estimate'
POSE_TRUE = 'umd/pose_true'
GOAL = 'umd/goal'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

JOINT_NAME = 'rpm_joint'
FRAME_BASE = 'rpm_base'
FRAME_RPM = 'rpm'

#: Topic name -> ROS type name (``pkg/msg/Type``), as stored in bags.
TOPIC_TYPES: dict[str, str] = {
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    VELOCITY_COMMAND: 'std_msgs/msg/Float64MultiArray',
    DISTURBANCE_TORQUE: 'geometry_msgs/msg/WrenchStamped',
    POSE_ESTIMATE: 'geometry_msgs/msg/PoseWithCovarianceStamped',
    POSE_TRUE: 'geometry_msgs/msg/PoseStamped',
    GOAL: 'geometry_msgs/msg/PointStamped',
    CLOCK: 'rosgraph_msgs/msg/Clock',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}

#: Publisher history depth required by the contract (reliable, volatile, keep-last >= 100).
QOS_DEPTH = 100
