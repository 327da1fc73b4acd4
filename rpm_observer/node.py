"""``rpm_observer``: the disturbance observer as a ROS 2 node (wiring around
:class:`rpm_observer.stream.ObserverStream`, where every per-sample rule lives).

One ``rpm/disturbance_torque`` per valid ``rpm/joint_states`` sample, with that sample's stamp;
refused samples are counted by reason and reported on ``/diagnostics``; a watchdog reports a
stall when no valid sample arrived for ``stall_timeout``.
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from msg_defs.liveness import Liveness, Throttle
from msg_defs.params import ARRAY_SPECS, PHYSICAL_SPECS, ParamSpec
from msg_defs.ros_io import (PUB_QOS, SUB_QOS, NodeHelper, declare_array_specs, declare_specs,
                             main_for, raw_joint_fields, torque_encoder)
from msg_defs.topics import DISTURBANCE_TORQUE, JOINT_NAME, JOINT_STATES
from rpm_observer.dob import DobConfig
from rpm_observer.stream import ObserverStream

__all__ = ['ObserverNode', 'main', 'OBSERVER_SPECS']

#: Watchdog period, s.
WATCHDOG_PERIOD = 0.02
_SHARED = ('torque_constant', 'rotor_inertia', 'viscous_friction', 'observer_cutoff',
           'sample_rate', 'coulomb_friction', 'coulomb_friction_asymmetry')
#: the identified cogging map the observer subtracts, the torque ripple it corrects and the
#: speed residual it subtracts (arrays)
_COGGING = tuple(s for s in ARRAY_SPECS
                 if s.name in ('cogging_harmonics', 'torque_ripple_harmonics',
                               'speed_residual_table'))
OBSERVER_SPECS: tuple[ParamSpec, ...] = (
    *(s for s in PHYSICAL_SPECS if s.name in _SHARED),
    ParamSpec('stall_timeout', 0.15, 's', 'no valid sample for this long is a stall', 0.0, 60.0,
              True),
    ParamSpec('joint_name', JOINT_NAME, '', 'joint name expected in rpm/joint_states'),
)
_KEYS = tuple(s.name for s in _COGGING)


class ObserverNode(Node):
    """rpm/joint_states -> DOB (eq. 8) -> rpm/disturbance_torque."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rpm_observer', **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_observer')
        vals = {**declare_specs(self, OBSERVER_SPECS), **declare_array_specs(self, _COGGING)}
        self.stream = ObserverStream(DobConfig(**{k: vals[k] for k in (*_SHARED, *_KEYS)}),
                                     joint_name=vals['joint_name'])
        self.live = Liveness(vals['stall_timeout'], time.monotonic())
        self._gap_log = Throttle(1.0)     # s: at most one data-gap warning (and report) a second
        self.helper.add_validator(self._on_params)
        self._pub = self.create_publisher(WrenchStamped, DISTURBANCE_TORQUE, PUB_QOS)
        self._enc = torque_encoder()            # 500 Hz in and out as bytes (msg_defs.cdr)
        self.create_subscription(JointState, JOINT_STATES, self._on_joint_state, SUB_QOS, raw=True)
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(1.0, self._report)

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        vals = {s.name: s.check(changes[s.name]) for s in (*OBSERVER_SPECS, *_COGGING)
                if s.name in changes}
        jn = changes.get('joint_name', self.stream.joint_name)
        if not isinstance(jn, str) or not jn:
            return f'parameter joint_name must be a non-empty string, got {jn!r}'
        shared = {k: v for k, v in vals.items() if k in (*_SHARED, *_KEYS)}
        if shared:
            cur = {k: getattr(self.stream.cfg, k) for k in (*_SHARED, *_KEYS)}
            self.stream.configure(DobConfig(**{**cur, **shared}))
        self.live.stall_timeout = vals.get('stall_timeout', self.live.stall_timeout)
        self.stream.joint_name = jn
        return None

    def _on_joint_state(self, raw: bytes) -> None:
        f = raw_joint_fields(raw)
        out = f if isinstance(f, str) else self.stream.push(**f)
        if isinstance(out, str):
            self.helper.reject(out)
            return
        if out.gap and (k := self._gap_log.due(time.monotonic())):
            self.get_logger().warning(f'data gap of {out.step_s:.4f} s ({k} since the last '
                                      f'report, {self.stream.gaps} so far): observer restarted')
            self._report()
        if self.live.mark(time.monotonic()):
            self.get_logger().info('joint states resumed')
            self._report()
        self._pub.publish(self._enc.encode(out.sample.stamp_ns, out.torque))

    def _watchdog(self) -> None:
        if self.live.check(time.monotonic()):
            self.get_logger().warning(
                f'stall: no valid joint state for {self.live.stall_timeout:g} s')
            self._report()

    def _report(self) -> None:
        rate = self.live.update_rate(time.monotonic())
        level, msg = (1, 'stall: no joint states') if self.live.stalled else (0, 'ok')
        if not self.live.stalled and self.helper.rejections.total:
            msg = f'ok, {self.helper.rejections.total} sample(s) rejected'
        self.helper.publish_diagnostics(level, msg, {
            'input_rate_hz': f'{rate:.1f}', 'samples': self.stream.samples,
            'gaps': self.stream.gaps, 'stalled': self.live.stalled,
            'observer_cutoff': self.stream.cfg.observer_cutoff,
        })


main = main_for(ObserverNode)
