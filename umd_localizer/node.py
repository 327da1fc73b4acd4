"""The localizer as a ROS 2 node (thin shell around :func:`umd_localizer.base.make_estimator`).

Pairs ``rpm/joint_states`` with ``rpm/disturbance_torque`` by exact stamp, feeds each pair to the
estimator chosen by the ``estimator`` parameter and publishes ``umd/pose_estimate`` with the
sample's stamp whenever the estimate is valid and finite. A torque stamp step larger than
:data:`GAP_PERIODS` periods is a data gap (``notify_gap``); a watchdog reports a stall.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from typing import Any

import numpy as np

from rclpy.node import Node
from geometry_msgs.msg import PoseWithCovarianceStamped, WrenchStamped
from sensor_msgs.msg import JointState

from msg_defs import convert
from msg_defs.errors import ParameterError
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, PhysicalParams
from msg_defs.ros_io import (NODE_EXECUTOR, PUB_QOS, SUB_QOS, NodeHelper, declare_specs,
                             declare_value, main_for)
from msg_defs.topics import DISTURBANCE_TORQUE, JOINT_NAME, JOINT_STATES, POSE_ESTIMATE
from msg_defs.validate import JointSample
from umd_localizer.base import Localizer, LocalizerOutput
from umd_localizer.registry import default_estimator, make_estimator

__all__ = ['LocalizerNode', 'main', 'GAP_PERIODS', 'LOCALIZER_SPECS', 'default_estimator']

GAP_PERIODS = 3.0
WATCHDOG_PERIOD = 0.02
#: Most unpaired samples kept per input (about 1 s at 500 Hz).
PAIR_BUFFER = 500
MODES = ('1d', '2d')

LOCALIZER_SPECS: tuple[ParamSpec, ...] = (
    *PHYSICAL_SPECS,
    ParamSpec('thesis_delta', 1e-5, 'm', "thesis estimator: bound on the per-sample step",
              0.0, 0.1, True),
    ParamSpec('thesis_span', 1000.0, 'samples', 'thesis estimator: moving-average length',
              1.0, 1e6),
    ParamSpec('stall_timeout', 0.15, 's', 'no valid input for this long is a stall', 0.0, 60.0,
              True),
)
_SPEC = {s.name: s for s in LOCALIZER_SPECS}
_PHYS = set(PhysicalParams.__dataclass_fields__) - {'extra'}




class LocalizerNode(Node):
    """(rpm/joint_states, rpm/disturbance_torque) -> estimator -> umd/pose_estimate."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('umd_localizer', **kwargs)
        self.helper = NodeHelper(self, hardware_id='umd_localizer')
        # ---- parameters: all declared here
        vals = declare_specs(self, LOCALIZER_SPECS)
        self.estimator_name = str(declare_value(
            self, 'estimator', default_estimator(), 'estimator: thesis | ekf | ...'))
        self.mode = str(declare_value(self, 'mode', '1d', "estimated coordinates: '1d' (p_y) or "
                                      "'2d' (p_y, p_z)"))
        self.joint_name = str(declare_value(self, 'joint_name', JOINT_NAME,
                                            'joint name expected in rpm/joint_states'))
        self.params = PhysicalParams(**{k: v for k, v in vals.items() if k in _PHYS})
        self.thesis_delta = vals['thesis_delta']
        self.thesis_span = self._span(vals['thesis_span'])
        self.stall_timeout = vals['stall_timeout']
        self._check_mode(self.mode)
        self.helper.add_validator(self._validate)
        # ---- core and I/O
        self.est: Localizer = self._build(self.params, self.estimator_name, self.mode,
                                          self.thesis_delta, self.thesis_span)
        self._pub = self.create_publisher(PoseWithCovarianceStamped, POSE_ESTIMATE, PUB_QOS)
        self.create_subscription(JointState, JOINT_STATES, self._on_joint_state, SUB_QOS)
        self.create_subscription(WrenchStamped, DISTURBANCE_TORQUE, self._on_torque, SUB_QOS)
        self._joints: OrderedDict[int, JointSample] = OrderedDict()
        self._torques: OrderedDict[int, float] = OrderedDict()
        self.last_joint: int | None = None
        self.last_torque: int | None = None
        self.last_paired: int | None = None
        self.estimates = 0
        self.unmatched = 0
        self.gaps = 0
        self.invalid = 0
        self.coupled: bool | None = None
        self.stalled = False
        self.last_p = np.array([0.0, self.params.umd_initial_position, -self.params.gap])
        self._last_rx = time.monotonic()
        self._rate_n, self._rate_t, self._rate = 0, time.monotonic(), 0.0
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(1.0, self._report)
        self.get_logger().info(f'estimator {self.estimator_name!r}, mode {self.mode}')

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def _span(v: float) -> int:
        if v != int(v):
            msg = f'parameter thesis_span = {v} must be an integer'
            raise ParameterError(msg)
        return int(v)

    @staticmethod
    def _check_mode(mode: Any) -> None:
        if mode not in MODES:
            msg = f'parameter mode = {mode!r} is not one of {list(MODES)}'
            raise ParameterError(msg)

    @staticmethod
    def _build(params: PhysicalParams, name: str, mode: str, delta: float, span: int
               ) -> Localizer:
        options: dict[str, Any] = {'mode': mode}
        if name == 'thesis':
            options.update(delta=delta, span=span)
        try:
            return make_estimator(name, params, 1, **options)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ParameterError):
                raise
            msg = f'parameter estimator = {name!r} cannot be built: {exc}'
            raise ParameterError(msg) from exc

    def _validate(self, changes: dict[str, Any]) -> str | None:
        vals = {k: _SPEC[k].check(v) for k, v in changes.items() if k in _SPEC}
        name = changes.get('estimator', self.estimator_name)
        mode = changes.get('mode', self.mode)
        if not isinstance(name, str):
            return f'parameter estimator must be a string, got {name!r}'
        self._check_mode(mode)
        jn = changes.get('joint_name', self.joint_name)
        if not isinstance(jn, str) or not jn:
            return f'parameter joint_name must be a non-empty string, got {jn!r}'
        span = self._span(vals['thesis_span']) if 'thesis_span' in vals else self.thesis_span
        delta = vals.get('thesis_delta', self.thesis_delta)
        phys = {k: v for k, v in vals.items() if k in _PHYS}
        rebuild = bool(phys) or name != self.estimator_name or mode != self.mode or (
            name == 'thesis' and ('thesis_span' in vals or 'thesis_delta' in vals))
        if rebuild:
            # restart from the latest estimate, not from the configured start position
            start = float(self.last_p[1]) if self.estimates else self.params.umd_initial_position
            params = self.params.replace(**phys)
            est = self._build(params.replace(umd_initial_position=start), name, mode, delta,
                              span)
            self.est, self.params = est, params
            self.get_logger().info(f'estimator rebuilt: {name!r}, mode {mode}, from p_y '
                                   f'{start:.4f} m')
        self.estimator_name, self.mode, self.thesis_span, self.thesis_delta = (
            name, mode, span, delta)
        if 'stall_timeout' in vals:
            self.stall_timeout = vals['stall_timeout']
        if 'joint_name' in changes:
            self.joint_name = changes['joint_name']
        return None

    # ------------------------------------------------------------------ I/O
    def _on_joint_state(self, msg: JointState) -> None:
        try:
            s = convert.joint_sample(msg, self.last_joint, self.joint_name)
        except (TypeError, ValueError, AttributeError) as exc:
            self.helper.reject(f'malformed joint state: {exc}')
            return
        if isinstance(s, str):
            self.helper.reject(s)
            return
        self.last_joint = s.stamp_ns
        self._mark_alive()
        if s.stamp_ns in self._torques:
            self._pair(s, self._torques.pop(s.stamp_ns))
            return
        self._joints[s.stamp_ns] = s
        self._bound(self._joints)

    def _on_torque(self, msg: WrenchStamped) -> None:
        try:
            stamp, tau = convert.torque_of(msg)
        except (TypeError, ValueError, AttributeError) as exc:
            self.helper.reject(f'malformed torque: {exc}')
            return
        if not np.isfinite(tau):
            self.helper.reject(f'torque {tau} is not finite')
            return
        if self.last_torque is not None and stamp <= self.last_torque:
            self.helper.reject(f'torque stamp {stamp} ns is not newer than the previous '
                               f'{self.last_torque} ns')
            return
        self.last_torque = stamp
        s = self._joints.pop(stamp, None)
        if s is None:
            self._torques[stamp] = tau
            self._bound(self._torques)
            return
        self._pair(s, tau)

    def _bound(self, buf: OrderedDict[int, Any]) -> None:
        while len(buf) > PAIR_BUFFER:
            buf.popitem(last=False)
            self.unmatched += 1

    def _drop_older(self, stamp: int) -> None:
        for buf in (self._joints, self._torques):
            while buf and next(iter(buf)) < stamp:
                buf.popitem(last=False)
                self.unmatched += 1

    def _pair(self, s: JointSample, tau: float) -> None:
        self._drop_older(s.stamp_ns)
        h = 1.0 / self.params.sample_rate
        if self.last_paired is not None:
            step = (s.stamp_ns - self.last_paired) * 1e-9
            if step <= 0:
                self.helper.reject('paired stamp not newer than the previous pair')
                return
            if step > GAP_PERIODS * h:
                self.gaps += 1
                self.est.notify_gap(np.array([True]), step - h)
                self.get_logger().warning(f'data gap of {step:.4f} s ({self.gaps} so far)')
                self._report()
        self.last_paired = s.stamp_ns
        out = self._estimate(s, tau)
        if out is None:
            return
        p, cov = out.p[0], out.cov[0]
        if not bool(out.valid[0]):
            self.invalid += 1          # warm-up: nothing to publish yet
            return
        if not (np.isfinite(p).all() and np.isfinite(cov).all()):
            self.invalid += 1
            self.helper.reject('non-finite estimate (not published)')
            return
        self.last_p = p.copy()
        self.estimates += 1
        self._pub.publish(convert.pose_estimate_msg(s.stamp_ns, p, cov))
        coupled = bool(out.coupled[0])
        if coupled != self.coupled:
            was, self.coupled = self.coupled, coupled
            if was is not None:
                self.get_logger().warning('estimator: ' + ('coupled' if coupled else
                                                           'stepped out'))
                self._report()

    def _estimate(self, s: JointSample, tau: float) -> LocalizerOutput | None:
        try:
            return self.est.update([s.theta], [s.omega], [tau])
        except (ValueError, FloatingPointError, ArithmeticError) as exc:
            self.helper.reject(f'estimator failed: {exc}')
            return None

    def _mark_alive(self) -> None:
        self._last_rx = time.monotonic()
        if self.stalled:
            self.stalled = False
            self.get_logger().info('inputs resumed')
            self._report()

    def _watchdog(self) -> None:
        if not self.stalled and time.monotonic() - self._last_rx > self.stall_timeout:
            self.stalled = True
            self.get_logger().warning(f'stall: no valid input for {self.stall_timeout:g} s')
            self._report()

    def _report(self) -> None:
        now = time.monotonic()
        if now - self._rate_t > 0.5:
            self._rate = (self.estimates - self._rate_n) / (now - self._rate_t)
            self._rate_n, self._rate_t = self.estimates, now
        coupled = True if self.coupled is None else self.coupled
        if self.stalled:
            level, msg = 1, 'stall: no inputs'
        elif not coupled:
            level, msg = 1, 'stepped out'
        else:
            level, msg = 0, 'coupled'
        if self.gaps:
            msg += f', {self.gaps} data gap(s)'
        self.helper.publish_diagnostics(level, msg, {
            'estimator': self.estimator_name, 'mode': self.mode,
            'estimate_rate_hz': f'{self._rate:.1f}', 'estimates': self.estimates,
            'coupled': coupled, 'gaps': self.gaps, 'unmatched': self.unmatched,
            'invalid_estimates': self.invalid, 'stalled': self.stalled,
            'p_y': f'{self.last_p[1]:.5f}', 'p_z': f'{self.last_p[2]:.5f}',
        })


main = main_for(LocalizerNode, NODE_EXECUTOR)
