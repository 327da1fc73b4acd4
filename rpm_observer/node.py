"""The disturbance observer as a ROS 2 node (thin shell around :mod:`rpm_observer.dob`).

One ``rpm/disturbance_torque`` per valid ``rpm/joint_states`` sample, with that sample's stamp.
Invalid samples (NaN, wrong lengths or joint name, stamps not newer than the last one) are
rejected, counted and reported; a stamp gap of more than :data:`GAP_PERIODS` sample periods is a
data gap (the observer restarts). A watchdog reports a stall when no valid sample arrived for
``stall_timeout``.
"""
from __future__ import annotations

import math
import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from msg_defs import convert
from msg_defs.params import ARRAY_SPECS, PHYSICAL_SPECS, ParamSpec
from msg_defs.ros_io import (NODE_EXECUTOR, PUB_QOS, SUB_QOS, NodeHelper, declare_array_specs,
                             declare_specs, declare_value, main_for)
from msg_defs.topics import DISTURBANCE_TORQUE, JOINT_NAME, JOINT_STATES
from msg_defs.validate import JointSample
from rpm_observer.dob import DisturbanceObserver, DobConfig

__all__ = ['ObserverNode', 'main', 'GAP_PERIODS', 'OBSERVER_SPECS']

#: A stamp step larger than this many nominal periods is a data gap.
GAP_PERIODS = 3.0
#: Watchdog period, s.
WATCHDOG_PERIOD = 0.02

_SHARED = ('torque_constant', 'rotor_inertia', 'viscous_friction', 'observer_cutoff',
           'sample_rate', 'coulomb_friction', 'coulomb_friction_asymmetry')
#: the identified cogging map the observer subtracts (an array parameter)
_COGGING = 'cogging_harmonics'
OBSERVER_SPECS: tuple[ParamSpec, ...] = (
    *(s for s in PHYSICAL_SPECS if s.name in _SHARED),
    ParamSpec('stall_timeout', 0.15, 's', 'no valid sample for this long is a stall', 0.0, 60.0,
              True),
)
_SPEC = {s.name: s for s in OBSERVER_SPECS}


class ObserverNode(Node):
    """rpm/joint_states -> DOB (eq. 8) -> rpm/disturbance_torque."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rpm_observer', **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_observer')
        # ---- parameters: all declared here
        vals = declare_specs(self, OBSERVER_SPECS)
        self.joint_name = str(declare_value(self, 'joint_name', JOINT_NAME,
                                            'joint name expected in rpm/joint_states'))
        cog = declare_array_specs(self, [s for s in ARRAY_SPECS if s.name == _COGGING])[_COGGING]
        self.cfg = DobConfig(**{k: vals[k] for k in _SHARED}, cogging_harmonics=cog)
        self.stall_timeout = vals['stall_timeout']
        self.helper.add_validator(self._validate)
        # ---- core and I/O
        self.dob = DisturbanceObserver(self.cfg, 1)
        self._pub = self.create_publisher(WrenchStamped, DISTURBANCE_TORQUE, PUB_QOS)
        self.create_subscription(JointState, JOINT_STATES, self._on_joint_state, SUB_QOS)
        self.last_stamp: int | None = None
        self.samples = 0
        self.gaps = 0
        self.stalled = False
        self._last_rx = time.monotonic()
        self._rate_n, self._rate_t, self._rate = 0, time.monotonic(), 0.0
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(1.0, self._report)

    # ------------------------------------------------------------------ parameters
    def _validate(self, changes: dict[str, Any]) -> str | None:
        vals: dict[str, Any] = {}
        for k, v in changes.items():
            if k in _SPEC:
                vals[k] = _SPEC[k].check(v)
            elif k == 'joint_name' and (not isinstance(v, str) or not v):
                return f'parameter joint_name must be a non-empty string, got {v!r}'
        shared = {k: v for k, v in vals.items() if k in _SHARED}
        if _COGGING in changes:
            shared[_COGGING] = ARRAY_SPECS[0].check(changes[_COGGING])
        if shared:
            cfg = DobConfig(**{**{k: getattr(self.cfg, k) for k in (*_SHARED, _COGGING)},
                               **shared})
            self.cfg = cfg
            self.dob = DisturbanceObserver(cfg, 1)     # restarts at the next sample
        if 'stall_timeout' in vals:
            self.stall_timeout = vals['stall_timeout']
        if 'joint_name' in changes:
            self.joint_name = changes['joint_name']
        return None

    # ------------------------------------------------------------------ I/O
    def _on_joint_state(self, msg: JointState) -> None:
        try:
            s = convert.joint_sample(msg, self.last_stamp, self.joint_name)
        except (TypeError, ValueError, AttributeError) as exc:
            self.helper.reject(f'malformed joint state: {exc}')
            return
        if isinstance(s, str):
            self.helper.reject(s)
            return
        self._process(s)

    def _process(self, s: JointSample) -> None:
        h = 1.0 / self.cfg.sample_rate
        if self.last_stamp is not None:
            step = (s.stamp_ns - self.last_stamp) * 1e-9
            if step > GAP_PERIODS * h:
                self.gaps += 1
                self.dob.reset()
                self.get_logger().warning(
                    f'data gap of {step:.4f} s ({self.gaps} so far): observer restarted')
                self._report()
        self.last_stamp = s.stamp_ns
        self._last_rx = time.monotonic()
        self.samples += 1
        if self.stalled:
            self.stalled = False
            self.get_logger().info('joint states resumed')
            self._report()
        t_est = float(self.dob.update([s.effort], [s.omega], theta=[s.theta])[0])
        if not math.isfinite(t_est):  # pragma: no cover - finite inputs give finite output
            self.helper.reject('non-finite torque estimate')
            self.dob.reset()
            return
        self._pub.publish(convert.torque_msg(s.stamp_ns, t_est))

    def _watchdog(self) -> None:
        if not self.stalled and time.monotonic() - self._last_rx > self.stall_timeout:
            self.stalled = True
            self.get_logger().warning(
                f'stall: no valid joint state for {self.stall_timeout:g} s')
            self._report()

    def _report(self) -> None:
        now = time.monotonic()
        if now - self._rate_t > 0.5:
            self._rate = (self.samples - self._rate_n) / (now - self._rate_t)
            self._rate_n, self._rate_t = self.samples, now
        level, msg = (1, 'stall: no joint states') if self.stalled else (0, 'ok')
        if not self.stalled and self.helper.rejections.total:
            msg = f'ok, {self.helper.rejections.total} sample(s) rejected'
        self.helper.publish_diagnostics(level, msg, {
            'input_rate_hz': f'{self._rate:.1f}', 'samples': self.samples, 'gaps': self.gaps,
            'stalled': self.stalled, 'observer_cutoff': self.cfg.observer_cutoff,
        })


main = main_for(ObserverNode, NODE_EXECUTOR)
