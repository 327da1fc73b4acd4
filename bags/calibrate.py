"""``umd_calibrate``: calibrate the drive (inertia, friction, cogging) before the roller goes in.

Three sources of the same calibration motion (:func:`rpm_calib.core.calibration_motion`:
constant speeds both ways, ramped velocity steps, a slow turn):

    umd_calibrate --out rig.yaml                      # live: drives rpm/velocity_command
    umd_calibrate BAG --out rig.yaml                  # offline: a recorded run of the motion
    umd_calibrate --simulate --out rig.yaml           # the simulator, with --sim-* friction

It identifies J, B, the Coulomb friction per direction and the cogging map
(:func:`rpm_calib.core.identify`), prints a report, and writes the parameter file every node
reads (``--params-file`` gives the base values it copies, e.g. the datasheet's K_t) and
optionally ``--figure`` (the fits) and ``--json``. It refuses, with the reason, data that cannot
identify a parameter (exit code 3). ``--record BAG`` keeps the live or simulated run as a bag.

This tool sits with the bag tools because it reads and writes bags; the identification is the
pure core :mod:`rpm_calib`, the live run its node :mod:`rpm_calib.node`.
"""
from __future__ import annotations

import argparse
import json
import struct
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from msg_defs.errors import CalibrationRefused, UmdError
from msg_defs.params import PhysicalParams, load_params_file
from msg_defs.topics import JOINT_NAME, JOINT_STATES, POSE_TRUE
from rpm_observer.dob import RESIDUAL_TOLERANCE, DisturbanceObserver, DobConfig, smoothed_speed
from rpm_observer.stream import ObserverStream
from rpm_calib.core import CalibConfig, Calibration, MotionConfig, base_motion_end, \
    calibration_motion, fit_2theta, identify, shrink_2theta, summary_lines
from rpm_calib.report import params_yaml, summary_dict, write_figure
from rpm_sim.model import SimOptions, Simulator

from bags.reader import open_bag, require_topic
from bags.writer import BagWriter, make_qos

__all__ = ['Run', 'simulate_run', 'read_run', 'write_run', 'calibrate', 'main', 'REMOVED_MOMENT',
           'speed_residuals', 'RESIDUAL_SETTLE']

Array = NDArray[np.float64]
T0_NS = 1_700_000_000_000_000_000
#: The roller's moment in a simulated "roller removed" run, A*m^2 (it cannot be 0).
REMOVED_MOMENT = 1e-9


@dataclass(frozen=True)
class Run:
    """A recorded run: stamps (ns), angle (rad), velocity (rad/s), effort (N*m), shapes (k,);
    ``p_true`` (k, 3), m, where the simulator knows it."""

    stamps: NDArray[np.int64]
    theta: Array
    omega: Array
    effort: Array
    p_true: Array | None = None

    @property
    def t(self) -> Array:
        """Seconds since the first sample."""
        return (self.stamps - self.stamps[0]) * 1e-9 if self.stamps.size else np.zeros(0)


def simulate_run(truth: PhysicalParams, options: SimOptions, *,
                 motion: MotionConfig | None = None, roller: bool = False,
                 command: Any = None, duration: float | None = None) -> Run:
    """Run the simulator along the calibration motion (or ``command(t) -> rad/s``).

    ``roller=False`` removes the roller (its moment becomes :data:`REMOVED_MOMENT`).
    """
    prm = truth if roller else truth.replace(umd_moment=REMOVED_MOMENT)
    sim = Simulator(prm, options)
    if command is None:
        tk, wk = calibration_motion(motion)
        end = float(tk[-1])

        def command(t: float) -> float:
            return float(np.interp(t, tk, wk))
    else:
        end = float(duration if duration is not None else 0.0)
    k = int(round(end * prm.sample_rate))
    st = np.zeros(k, np.int64)
    th, om, ef = np.zeros(k), np.zeros(k), np.zeros(k)
    pt = np.zeros((k, 3))
    cmd = 0.0
    for i in range(k):
        s = sim.step(cmd)
        st[i] = T0_NS + int(round(s.t * 1e9))
        th[i], om[i], ef[i] = s.theta[0], s.omega[0], s.effort[0]
        pt[i] = s.p[0]
        cmd = command(s.t)
    return Run(stamps=st, theta=th, omega=om, effort=ef, p_true=pt)


def read_run(path: str | Path, *, joint_name: str = JOINT_NAME,
             namespace: str | None = None) -> tuple[Run, int]:
    """The valid joint states of a bag (as the observer would accept them) and the number
    rejected (wrong name, non-finite, implausible, stamp not newer)."""
    from bags.reestimate import read_joint_states

    with open_bag(path) as bag:
        js = require_topic(bag, JOINT_STATES, namespace)
        _, st, th, w, ef, names = read_joint_states(bag, js.name)
    st_a = np.asarray(st, dtype=np.int64)
    th_a, w_a, ef_a = (np.asarray(v, dtype=float) for v in (th, w, ef))
    # the observer's own rule (one definition), not a copy of it
    stream = ObserverStream(DobConfig.from_params(PhysicalParams()), joint_name=joint_name)
    ok, rejected = stream.validate(st_a, th_a, w_a, ef_a, names)
    return Run(stamps=st_a[ok], theta=th_a[ok], omega=w_a[ok], effort=ef_a[ok]), int(
        sum(rejected.values()))


def _template(data: bytes, values: Sequence[bytes]) -> list[int]:
    offs = [data.find(v) for v in values]
    if min(offs) < 0:   # pragma: no cover - the typestore's layout always holds them
        msg = 'cannot locate the fields of the message template'
        raise UmdError(msg)
    return offs


def write_run(path: str | Path, run: Run, *, overwrite: bool = False) -> Path:
    """Write ``run`` as an MCAP bag: rpm/joint_states and, where known, umd/pose_true."""
    from bags.messages import joint_state_cdr

    sec, nsec = 0x5E_C0_12_34, 0x0A_BC_DE_F1
    stamp = sec * 1_000_000_000 + nsec
    s1, s2, s3, s4, s5, s6 = (1.0e-300 * (i + 1) for i in range(6))
    pk = struct.Struct('<iI').pack
    f8 = struct.Struct('<d')
    with BagWriter(path, overwrite=overwrite) as w:
        ts = w.typestore
        hj = w.add_topic('/' + JOINT_STATES, 'sensor_msgs/msg/JointState', qos=[make_qos()])
        tpl = joint_state_cdr(ts, stamp, s1, s2, s3, JOINT_NAME)
        o_st, o_th, o_w, o_e = _template(tpl, [pk(sec, nsec), f8.pack(s1), f8.pack(s2),
                                               f8.pack(s3)])
        hp, ptpl, offs = None, b'', [0, 0]
        if run.p_true is not None:
            t = ts.types
            pose = t['geometry_msgs/msg/Pose'](
                position=t['geometry_msgs/msg/Point'](x=s4, y=s5, z=s6),
                orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
            hdr = t['std_msgs/msg/Header'](
                stamp=t['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id='rpm_base')
            msg = t['geometry_msgs/msg/PoseStamped'](header=hdr, pose=pose)
            ptpl = bytes(ts.serialize_cdr(msg, 'geometry_msgs/msg/PoseStamped'))
            offs = _template(ptpl, [pk(sec, nsec), struct.pack('<3d', s4, s5, s6)])
            hp = w.add_topic('/' + POSE_TRUE, 'geometry_msgs/msg/PoseStamped', qos=[make_qos()])
        buf = bytearray(tpl)
        pbuf = bytearray(ptpl)
        for i in range(run.stamps.size):
            ns = int(run.stamps[i])
            sp = pk(ns // 1_000_000_000, ns % 1_000_000_000)
            buf[o_st:o_st + 8] = sp
            buf[o_th:o_th + 8] = f8.pack(float(run.theta[i]))
            buf[o_w:o_w + 8] = f8.pack(float(run.omega[i]))
            buf[o_e:o_e + 8] = f8.pack(float(run.effort[i]))
            w.write(hj, ns, bytes(buf))
            if hp is not None and run.p_true is not None:
                pbuf[offs[0]:offs[0] + 8] = sp
                pbuf[offs[1]:offs[1] + 24] = struct.pack('<3d', *run.p_true[i])
                w.write(hp, ns, bytes(pbuf))
    return Path(path)


def calibrate(run: Run, cfg: CalibConfig | None = None, *, motion: MotionConfig | None = None,
              base: PhysicalParams | None = None, keep: Sequence[str] = ()) -> Calibration:
    """:func:`rpm_calib.core.identify` on a run (stamps -> seconds).

    With ``motion.residual_speeds_hz`` set, the identification uses the run before the motion's
    speed-residual part (:func:`rpm_calib.core.base_motion_end`, from the first sample), and
    :func:`speed_residuals` then measures the residual table on the whole run (each entry
    shrunk by its own noise, :func:`rpm_calib.core.shrink_2theta`) with the
    observer configured as ``base`` with the identified values, except the parameters named in
    ``keep``, which keep ``base``'s values: the observer must be the one that will run (a user
    who keeps the datasheet's J and B measures the residual with them; it depends on J).
    """
    if motion is None or not motion.residual_speeds_hz:
        return identify(run.t, run.theta, run.effort, cfg)
    t = run.t - run.t[0]
    k = int(np.searchsorted(t, base_motion_end(motion)))
    cal = identify(run.t[:k], run.theta[:k], run.effort[:k], cfg)
    speeds = [d * 2.0 * np.pi * f for d in motion.directions for f in motion.residual_speeds_hz]
    base = base or PhysicalParams()
    prm = cal.apply(base).replace(**{k: getattr(base, k) for k in keep})
    raw, sig = speed_residuals(run, prm, speeds)
    table: list[float] = []
    for i in range(len(sig)):
        w, a, b = raw[3 * i:3 * i + 3]
        c = shrink_2theta(a, b, sig[i])
        table += [w, c * a, c * b]
    return replace(cal, speed_residual_table=tuple(table), speed_residual_raw=raw,
                   sigma={**cal.sigma, 'speed_residual_table': sig})


#: s of each constant-speed stretch left out of the speed-residual fit (the observer's and the
#: velocity loop's transients after a ramp)
RESIDUAL_SETTLE = 1.0


def speed_residuals(run: Run, prm: PhysicalParams, speeds: Sequence[float]
                    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The observer's 2 theta residual at each speed (rad/s, signed) on a run without the
    roller: the observer configured from ``prm`` (its own table left out), its output where its
    smoothed speed selects that speed (:func:`rpm_observer.dob.speed_residual`'s rule), from
    :data:`RESIDUAL_SETTLE` s after it was last more than 50 % away, fitted by
    :func:`rpm_calib.core.fit_2theta`.
    Returns the flat table [W1, a1, b1, ...] as measured and the one-sigma per entry (from the
    scatter over the plateau's parts, :func:`rpm_calib.core.fit_2theta`); refuses a speed the
    run does not hold for at least 2 s after the settling."""
    cfg = replace(DobConfig.from_params(prm), speed_residual_table=())
    h = 1.0 / prm.sample_rate
    torque = DisturbanceObserver(cfg).run(run.effort, run.omega, run.theta)
    wbar = smoothed_speed(run.omega, h)
    settle = int(round(RESIDUAL_SETTLE / h))
    table: list[float] = []
    sig: list[float] = []
    for w in speeds:
        on = np.abs(wbar - w) <= RESIDUAL_TOLERANCE * abs(w)
        # settled: RESIDUAL_SETTLE s since the speed was last far (> 50 %) from w
        idx = np.arange(on.size)
        last_far = np.maximum.accumulate(np.where(np.abs(wbar - w) > 0.5 * abs(w), idx, -settle))
        keep = on & (idx - last_far >= settle)
        if keep.sum() * h < 2.0:
            msg = (f'the run holds {w / (2 * np.pi):+g} Hz for {keep.sum() * h:.2f} s after '
                   f'{RESIDUAL_SETTLE:g} s of settling; the speed residual needs >= 2 s')
            raise CalibrationRefused(msg)
        a_, b_, s_ = fit_2theta(torque[keep], run.theta[keep])
        table += [float(w), a_, b_]
        sig.append(s_)
    return tuple(table), tuple(sig)


# ------------------------------------------------------------------------------------- the CLI
def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='umd_calibrate', description=__doc__.split('\n')[0])
    ap.add_argument('bag', nargs='?', help='a recorded calibration run (else: live, or '
                    '--simulate)')
    ap.add_argument('--out', required=True, help='parameter file to write (YAML)')
    ap.add_argument('--params-file', default=None,
                    help='base parameters to copy (K_t, magnet, ...); default: the defaults')
    ap.add_argument('--figure', default=None, help='write a figure of the fits (PNG)')
    ap.add_argument('--json', default=None, help='write the summary as JSON')
    ap.add_argument('--record', default=None, help='keep the live/simulated run as this bag')
    ap.add_argument('--overwrite', action='store_true')
    ap.add_argument('--harmonics', type=int, default=12, help='cogging order K (%(default)s)')
    ap.add_argument('--ripple-harmonics', type=int, default=4,
                    help="order R of the torque constant's ripple; 0: none (%(default)s)")
    ap.add_argument('--min-speeds', type=int, default=3,
                    help='distinct steady speeds needed per direction (%(default)s)')
    ap.add_argument('--speeds', default='0.5,1,2,4,8', help='plateau speeds, Hz (%(default)s)')
    ap.add_argument('--hold', type=float, default=1.5, help='s per plateau (%(default)s)')
    ap.add_argument('--ramp', type=float, default=0.25, help='s per velocity step (%(default)s)')
    ap.add_argument('--slow-turns', type=float, default=8.0,
                    help='slow-turn revolutions (%(default)s; the ripple needs them)')
    ap.add_argument('--residual-speeds', default='',
                    help="speeds, Hz, at which to measure the observer's 2 theta residual "
                         '(speed_residual_table), each way, after the identification; e.g. '
                         "the search speeds '0.5,0.75,1,1.25,1.5,1.75,2' (default: none)")
    ap.add_argument('--residual-hold', type=float, default=6.0,
                    help='s per speed-residual plateau (%(default)s)')
    ap.add_argument('--wait', type=float, default=10.0, help='live: s to wait for the driver')
    ap.add_argument('--simulate', action='store_true', help='calibrate the simulator')
    ap.add_argument('--sim-coulomb', type=float, default=2e-3, help='simulated T_c, N*m')
    ap.add_argument('--sim-asymmetry', type=float, default=2e-4, help='simulated dT, N*m')
    ap.add_argument('--sim-stribeck', type=float, default=5e-4, help='simulated T_s, N*m')
    ap.add_argument('--sim-cogging', default='1e-4,-5e-5,3e-4,8e-4,0,0,0,0,0,0,6e-4,-2e-4',
                    help='simulated cogging [a1,b1,...], N*m')
    ap.add_argument('--sim-ripple', default='0,0,0.005,0',
                    help='simulated torque ripple [c1,d1,...], relative to K_t I')
    ap.add_argument('--sim-current', choices=('point', 'mean'), default='point',
                    help="the simulated driver's current reading")
    ap.add_argument('--seed', type=int, default=0)
    a = ap.parse_args(list(argv))
    if a.bag and a.simulate:
        ap.error('give a BAG or --simulate, not both')
    return a


def sim_options_from_args(a: argparse.Namespace) -> SimOptions:
    """The simulated drive of ``--simulate`` (a real drive's friction and cogging)."""
    cog = tuple(float(v) for v in a.sim_cogging.split(',') if v.strip())
    return SimOptions(sim_coulomb_friction=a.sim_coulomb, sim_coulomb_asymmetry=a.sim_asymmetry,
                      stribeck_torque=a.sim_stribeck, stribeck_velocity=0.5,
                      sim_cogging_harmonics=cog, current_sampling=a.sim_current, seed=a.seed,
                      ripple_harmonics=tuple(float(v) for v in a.sim_ripple.split(',')
                                             if v.strip()))


def main(argv: list[str] | None = None) -> None:
    full = list(sys.argv if argv is None else argv)
    cut = full.index('--ros-args') if '--ros-args' in full else len(full)
    args = parse_args(full[1:cut])            # ours before --ros-args; ROS's are for the node
    out = Path(args.out)
    if out.exists() and not args.overwrite:          # before the motor moves
        print(f'error: {out} exists (use --overwrite)', file=sys.stderr)
        sys.exit(2)
    try:
        base = PhysicalParams.from_mapping(load_params_file(args.params_file)) \
            if args.params_file else PhysicalParams()
        motion = MotionConfig(speeds_hz=tuple(float(s) for s in args.speeds.split(',')),
                              hold=args.hold, ramp=args.ramp, slow_turns=args.slow_turns,
                              residual_speeds_hz=tuple(
                                  float(s) for s in args.residual_speeds.split(',') if s.strip()),
                              residual_hold=args.residual_hold)
        cfg = CalibConfig(harmonics=args.harmonics, ripple_harmonics=args.ripple_harmonics,
                          min_speeds=args.min_speeds)
        rejected = 0
        if args.bag:
            run, rejected = read_run(args.bag)
            source = str(args.bag)
        elif args.simulate:
            run = simulate_run(base, sim_options_from_args(args), motion=motion)
            source = 'the simulator'
        else:
            from rpm_calib.node import record_live

            rec = record_live(motion, ros_args=full, wait=args.wait)
            run = Run(stamps=rec.stamps, theta=rec.theta, omega=rec.omega, effort=rec.effort)
            rejected, source = rec.rejected, 'a live run'
        if args.record:
            write_run(args.record, run, overwrite=args.overwrite)
        if rejected:
            print(f'{rejected} joint state(s) rejected (invalid or not newer)', file=sys.stderr)
        cal = calibrate(run, cfg, motion=motion, base=base)
    except CalibrationRefused as exc:
        print(f'error: {exc}', file=sys.stderr)
        sys.exit(3)
    except UmdError as exc:
        print(f'error: {exc}', file=sys.stderr)
        sys.exit(2)
    print('\n'.join(summary_lines(cal)))
    out.write_text(params_yaml(cal, base, source=source))
    print(f'wrote {out}')
    if args.figure:
        write_figure(cal, run.theta, args.figure, title=f'umd_calibrate on {source}')
        print(f'wrote {args.figure}')
    if args.json:
        Path(args.json).write_text(json.dumps({'source': source, **summary_dict(cal)},
                                              indent=1) + '\n')
