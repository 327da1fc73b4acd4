"""The position controller as a ROS 2 node (thin shell around :mod:`umd_controller`).

Silent until a goal arrives on ``umd/goal``. Then every ``umd/pose_estimate`` gives one
``rpm/velocity_command``. Goals outside the workspace (|p_y| > ``workspace_half_length``) are
refused. When the newest estimate is older than ``stale_timeout``, or the localizer reports on
``/diagnostics`` that the roller stepped out, a watchdog ramps the command to zero at no more
than ``max_accel`` and publishes it at the watchdog rate; the controller holds at zero until a
fresh estimate of a coupled roller arrives.

The default controller is ``safe`` (:mod:`umd_controller.safe`): its command stays below the
step-out frequency predicted at the pessimistic end of the estimate's uncertainty.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from std_msgs.msg import Float64MultiArray

from msg_defs import convert
from msg_defs.errors import ParameterError
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, PhysicalParams
from msg_defs.ros_io import (NODE_EXECUTOR, PUB_QOS, SUB_QOS, NodeHelper, declare_specs,
                             declare_value, main_for)
from msg_defs.topics import DIAGNOSTICS, GOAL, POSE_ESTIMATE, VELOCITY_COMMAND
from umd_controller.pid import PositionController
from umd_controller.registry import CONTROLLERS, make_controller
from umd_controller.safe import SAFE_PHYSICAL, SAFE_SPECS

__all__ = ['ControllerNode', 'main', 'CONTROLLER_SPECS']

WATCHDOG_PERIOD = 0.02
_PHYS_NAMES = ('sample_rate', *SAFE_PHYSICAL)
CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    *(s for s in PHYSICAL_SPECS if s.name in _PHYS_NAMES),
    *SAFE_SPECS,
    ParamSpec('stale_timeout', 0.2, 's', 'estimate older than this: ramp the command to zero',
              0.0, 60.0, True),
    ParamSpec('workspace_half_length', 0.15, 'm', 'goals with |p_y| above this are refused',
              0.0, 10.0, True),
    ParamSpec('max_accel', 50.0, 'rad/s^2', 'ramp rate of the safety stop (stale estimate or '
              'step-out)', 0.0, 1e6, True),
)
_SPEC = {s.name: s for s in CONTROLLER_SPECS}
_CORE = tuple(s.name for s in SAFE_SPECS) + tuple(
    n for n in _PHYS_NAMES if n != 'sample_rate')


class ControllerNode(Node):
    """umd/pose_estimate + umd/goal -> PID -> rpm/velocity_command."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('umd_controller', **kwargs)
        self.helper = NodeHelper(self, hardware_id='umd_controller')
        # ---- parameters: all declared here
        self.vals = declare_specs(self, CONTROLLER_SPECS)
        self.controller_name = str(declare_value(
            self, 'controller', 'safe', f'controller: {" | ".join(CONTROLLERS)}'))
        self.localizer_name = str(declare_value(
            self, 'localizer_name', 'umd_localizer',
            'node name whose /diagnostics "coupled" value reports step-out (relative: in '
            "this node's namespace; absolute: exactly that node)"))
        self.helper.add_validator(self._validate)
        # ---- core and I/O
        self.ctl: PositionController = self._build(self.controller_name, self.vals)
        self._pub = self.create_publisher(Float64MultiArray, VELOCITY_COMMAND, PUB_QOS)
        self.create_subscription(PoseWithCovarianceStamped, POSE_ESTIMATE, self._on_estimate,
                                 SUB_QOS)
        self.create_subscription(PointStamped, GOAL, self._on_goal, SUB_QOS)
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, SUB_QOS)
        self.localizer_coupled = True
        self.stepped_out = False
        self.upstream_stall = False
        self._report_stall = False
        self.goal: np.ndarray | None = None
        self.command = 0.0
        self.commands = 0
        self.goals = 0
        self.refused_goals = 0
        self.stale = False
        self.last_stamp: int | None = None
        self._last_rx = time.monotonic()
        self._last_wd = time.monotonic()
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(1.0, self._report)

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def _build(name: str, vals: dict[str, float]) -> PositionController:
        belief = PhysicalParams.from_mapping({k: vals[k] for k in _PHYS_NAMES})
        core = {k: vals[k] for k in _CORE if k not in _PHYS_NAMES}
        return make_controller(name, 1, params=belief, slip_factor=belief.slip_factor, **core)

    def _validate(self, changes: dict[str, Any]) -> str | None:
        vals = {k: _SPEC[k].check(v) for k, v in changes.items() if k in _SPEC}
        name = changes.get('controller', self.controller_name)
        if not isinstance(name, str):
            return f'parameter controller must be a string, got {name!r}'
        new = {**self.vals, **vals}
        if name != self.controller_name or any(k in vals for k in _CORE):
            self.ctl = self._build(name, new)      # refuses bad values with ParameterError
        self.vals, self.controller_name = new, name
        return None

    # ------------------------------------------------------------------ I/O
    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Follow the localizer's coupling state ('coupled' key of its status)."""
        for st in msg.status:
            if not self._is_my_localizer(str(st.name)):
                continue
            vals = {kv.key: str(kv.value).strip().lower() for kv in st.values}
            if 'coupled' in vals:
                coupled = vals['coupled'] not in ('false', '0', 'no')
                if coupled != self.localizer_coupled:
                    self.localizer_coupled = coupled
                    self.get_logger().warning(
                        'localizer reports ' + ('coupled again' if coupled else
                                                'STEP-OUT: ramping the command to zero'))
                    self._report()
            if 'stalled' in vals:
                stalled = vals['stalled'] in ('true', '1', 'yes')
                if stalled and not self.upstream_stall:
                    # the localizer saw its inputs stop: no fresh estimate will come, so stop
                    # now rather than after stale_timeout
                    self._last_rx = min(self._last_rx,
                                        time.monotonic() - self.vals['stale_timeout'] - 1e-3)
                    self._report_stall = True
                self.upstream_stall = stalled

    def _is_my_localizer(self, name: str) -> bool:
        """Is this /diagnostics status the localizer's of this graph? In a namespace only the
        localizer of the same namespace counts (/diagnostics is shared by every rig on the
        domain); in the root namespace any name ending in ``localizer_name`` does."""
        ns = self.get_namespace().strip('/')
        got, want = name.strip('/'), self.localizer_name.strip('/')
        if self.localizer_name.startswith('/') or ns:
            return got == (want if self.localizer_name.startswith('/') else f'{ns}/{want}')
        return got.endswith(want)

    def _on_goal(self, msg: PointStamped) -> None:
        try:
            g = convert.goal_of(msg)
        except (TypeError, ValueError, AttributeError) as exc:
            self.helper.reject(f'malformed goal: {exc}')
            return
        half = self.vals['workspace_half_length']
        if not np.isfinite(g).all():
            reason = f'goal {g.tolist()} is not finite'
        elif abs(g[1]) > half:
            reason = f'goal p_y = {g[1]:.4f} m is outside the workspace |p_y| <= {half:g} m'
        else:
            reason = ''
        if reason:
            self.refused_goals += 1
            self.helper.reject(reason)
            self.get_logger().warning(f'goal refused: {reason}')
            return
        if self.goal is None or not np.array_equal(g, self.goal):
            self.get_logger().info(f'goal p_y = {g[1]:.4f} m')
            self.goal = g
            self.goals += 1
            self._report()

    def _on_estimate(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            stamp, p, cov = convert.pose_estimate_of(msg)
        except (TypeError, ValueError, AttributeError) as exc:
            self.helper.reject(f'malformed estimate: {exc}')
            return
        if not (np.isfinite(p).all() and np.isfinite(cov).all()):
            self.helper.reject('estimate is not finite')
            return
        if self.last_stamp is not None and stamp <= self.last_stamp:
            self.helper.reject(f'estimate stamp {stamp} ns is not newer than {self.last_stamp}')
            return
        h = 1.0 / self.vals['sample_rate']
        dt = h if self.last_stamp is None else (stamp - self.last_stamp) * 1e-9
        self.last_stamp = stamp
        self._last_rx = time.monotonic()
        if self.stale:
            self.stale = False
            self.ctl.reset()           # no derivative kick or stale integral after the pause
            self.get_logger().info('estimates resumed')
            self._report()
        if self.goal is None or not self.localizer_coupled:
            return        # stepped out: the watchdog ramps to zero and holds there
        if self.stepped_out:
            self.stepped_out = False
            self.ctl.reset()
        u = self._control(p, cov, min(max(dt, 0.1 * h), 0.1))
        if u is None:
            return
        self._publish(u)

    def _control(self, p: np.ndarray, cov: np.ndarray, dt: float) -> float | None:
        """The one call of the controller core (issue 6 extends the controller here)."""
        assert self.goal is not None
        try:
            u = float(self.ctl.update(dt=dt, p_est=p[None, :], cov=cov[None, :, :],
                                      coupled=np.array([self.localizer_coupled]),
                                      goal=self.goal[None, :])[0])
        except (ValueError, ArithmeticError, ParameterError) as exc:
            self.helper.reject(f'controller failed: {exc}')
            return None
        if not math.isfinite(u):
            self.helper.reject('non-finite command (not published)')
            self.ctl.reset()
            return None
        return u

    def _publish(self, u: float) -> None:
        self.command = u
        self.commands += 1
        self._pub.publish(convert.velocity_command_msg(u))

    def _watchdog(self) -> None:
        now = time.monotonic()
        dt, self._last_wd = now - self._last_wd, now
        if self.goal is None:
            return
        if not self.localizer_coupled:
            self.stepped_out = True
        elif now - self._last_rx <= self.vals['stale_timeout']:
            return
        elif not self.stale:
            self.stale = True
            why = ('localizer reports a stall' if self._report_stall else
                   f'stale estimate (> {self.vals["stale_timeout"]:g} s)')
            self._report_stall = False
            self.get_logger().warning(f'{why}: ramping the command to zero')
            self._report()
        step = self.vals['max_accel'] * dt
        u = math.copysign(max(abs(self.command) - step, 0.0), self.command)
        self._publish(u)

    def _report(self) -> None:
        if self.goal is None:
            level, msg = 0, 'idle: no goal'
        elif not self.localizer_coupled:
            level, msg = 1, 'step-out reported by the localizer: stopping'
        elif self.stale:
            level, msg = 1, ('stale estimate: stopping (upstream stall)' if self.upstream_stall
                             else 'stale estimate: stopping')
        else:
            level, msg = 0, 'tracking'
        extra = {}
        diag = getattr(self.ctl, 'diagnostics', None)
        if callable(diag):
            extra = dict(diag(0))
        self.helper.publish_diagnostics(level, msg, {
            **extra,
            'controller': self.controller_name, 'stale': self.stale,
            'localizer_coupled': self.localizer_coupled,
            'goal_y': 'none' if self.goal is None else f'{self.goal[1]:.5f}',
            'command': f'{self.command:.4f}', 'commands': self.commands, 'goals': self.goals,
            'refused_goals': self.refused_goals,
        })


main = main_for(ControllerNode, NODE_EXECUTOR)
