"""Shared machinery of the experiments: the batched cell runner, parallel chunks, output.

Everything here is offline and deterministic given the seed. Design points:

* **One Simulator per chunk of cells.** Cells that share the motor run in one batched
  :class:`~rpm_sim.model.Simulator`; ``--jobs N`` splits the cells into N chunks, one process each.
* **Per-cell random streams.** Every random draw of a cell comes from its own generator,
  :func:`cell_rng`: the current noise of cell ``i`` from ``default_rng([seed, i])`` (the
  Simulator's own noise is switched off and the same white noise is added to the measured
  current here), every other draw (a run's truth and belief, its start, its slip field) from a
  spawn key ``(purpose, i)``. So a cell's result does not depend on how the cells are chunked,
  i.e. ``--jobs`` does not change any number, and no two streams are the same.
* **Per-cell cogging.** The mismatch scenario needs an unmodelled cogging torque scaled to each
  cell's coupling torque, which a single ``SimOptions.cogging_torque`` cannot express; a small
  Simulator subclass overrides :meth:`~rpm_sim.model.Simulator.cogging` per cell.
* **A real drive under the mismatch.** ``--mismatch`` also gives the truth's motor what a
  real drive has (:data:`MISMATCH_DRIVE`: Coulomb friction, Stribeck, cogging harmonics,
  ripple), and the belief what a calibration of a no-roller run of that drive identified
  (:func:`drive_calibration`, once per motor and process): the estimator knows the drive as
  well as ``umd_calibrate`` would tell it, no better. ``CellRun.torque_true`` is the load the
  compensated observer estimates (coupling plus the per-cell unmodelled cogging), without the
  drive's own friction.
* **Executors.** :func:`run_chunks` runs the chunks in this process, on ``--jobs`` local
  processes, or on a Dask distributed cluster (``--scheduler``, :mod:`.cluster`); every
  finished chunk streams to ``OUT/chunks/`` at once, so ``--resume`` skips finished chunks after
  an interruption. Because of the per-cell streams the rows are the same, bit for bit, with
  any executor and any number of workers.
* :func:`run_cells` is the loop of :func:`umd_run.pipeline.run_pipeline` (sample, DOB, localizer,
  controller) with those two additions, several estimators fed from one simulation, and a
  progress hook; ``test_experiments`` checks it equals ``run_pipeline`` bit for bit.

matplotlib is imported lazily, inside the plotting helpers only.
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import hashlib
import importlib
import inspect
import json
import math
import multiprocessing as mp
import os
import pickle
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams, load_params_file
from rpm_observer.dob import CellObservers, DobConfig
from rpm_sim.model import SimOptions, Simulator
from umd_localizer import model as umodel
from umd_localizer.registry import ESTIMATORS, make_estimator
from umd_run.crlb import BOUNDS
from umd_run.loop import command_after_sample

__all__ = [
    'Context', 'EstimatorSpec', 'CellSpec', 'CellRun', 'Progress', 'run_cells', 'run_chunks',
    'split', 'mismatch_belief', 'coupling_amplitude', 'stepout_limit', 'crlb_hook',
    'write_results', 'format_table', 'parse_estimators', 'plt', 'MISMATCH', 'MISMATCH_DRIVE',
    'SEARCH_RESIDUAL_SPEEDS_HZ', 'SEARCH_RESIDUAL_HOLD',
    'mismatch_drive', 'drive_calibration', 'RunOptions', 'run_options', 'ChunkStore',
    'unknown_start', 'first_acquired',
]

Array = NDArray[np.float64]

#: issue 4's mismatch scenario: relative errors of the estimator's belief, and the cogging
MISMATCH: dict[str, float] = {'rpm_moment': +0.05, 'umd_moment': -0.05,
                              'fluid_viscosity': +0.05, 'slip_factor': -0.05}
MISMATCH_COGGING = 0.02   #: unmodelled cogging amplitude / coupling torque amplitude
#: issue 16: the real drive of the mismatch scenario's truth (SimOptions fields): 2 mN*m of
#: Coulomb friction 10 % asymmetric, a Stribeck rise, cogging at 1x, 2x, 6x, 0.5 % ripple at 2x
MISMATCH_DRIVE: dict[str, Any] = {
    'sim_coulomb_friction': 2e-3, 'sim_coulomb_asymmetry': 2e-4, 'stribeck_torque': 5e-4,
    'stribeck_velocity': 0.5,
    'sim_cogging_harmonics': tuple(1e-3 * v for v in (0.1, -0.05, 0.3, 0.8, 0, 0, 0, 0, 0, 0,
                                                      0.6, -0.2)),
    'ripple_harmonics': (0.0, 0.0, 0.005, 0.0)}
_DRIVE_CALIBRATIONS: dict[tuple[Any, ...], dict[str, Any]] = {}


# ---------------------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator by registry name, with options; ``label`` names it in rows and figures."""

    name: str
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        if not self.options:
            return self.name
        return self.name + ':' + ','.join(f'{k}={v}' for k, v in sorted(self.options.items()))


def _value(text: str) -> Any:
    if text.lower() in ('true', 'false'):     # a switch, as in a ROS parameter file
        return text.lower() == 'true'
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_estimators(text: str) -> list[EstimatorSpec]:
    """``'ekf:mode=2d,block=5+thesis'`` -> specs. ``+`` separates estimators, ``,`` options."""
    specs = []
    for part in text.split('+'):
        part = part.strip()
        if not part:
            continue
        name, _, opts = part.partition(':')
        options = {}
        for kv in filter(None, opts.split(',')):
            k, sep, v = kv.partition('=')
            if not sep:
                msg = f'parameter estimator option {kv!r} must be KEY=VALUE'
                raise ParameterError(msg)
            options[k.strip()] = _value(v.strip())
        specs.append(EstimatorSpec(name.strip(), options))
    if not specs:
        msg = 'parameter estimator is empty'
        raise ParameterError(msg)
    return specs


@dataclass
class Context:
    """What every experiment receives from the command line."""

    out: Path
    params: PhysicalParams = field(default_factory=PhysicalParams)
    sim_options: SimOptions = field(default_factory=SimOptions)
    estimators: list[EstimatorSpec] = field(default_factory=lambda: [EstimatorSpec('thesis')])
    jobs: int = 1
    seed: int = 0
    quick: bool = False
    mismatch: bool = False
    controller: str = 'thesis'
    gap: float | None = None
    steps: list[float] | None = None
    progress: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_file(cls, out: Path, params_file: str | None, **kw: Any) -> Context:
        """Physical parameters and SimOptions fields from a ROS parameter YAML file."""
        params, opts = PhysicalParams(), SimOptions()
        if params_file:
            values = load_params_file(params_file)
            params = PhysicalParams.from_mapping(values)
            names = {f.name for f in dataclasses.fields(SimOptions)}
            opts = SimOptions(**{k: v for k, v in values.items() if k in names})
        return cls(out=out, params=params, sim_options=opts, **kw)


@dataclass(frozen=True)
class CellSpec:
    """One cell: its truth, the estimator's belief, and an unmodelled cogging amplitude (N*m)."""

    truth: PhysicalParams
    belief: PhysicalParams
    cogging: float = 0.0
    index: int = 0          #: global cell index, selects the cell's noise stream


# ---------------------------------------------------------------------------- scenario helpers
def coupling_amplitude(prm: PhysicalParams, *, p_y: float = 0.0, samples: int = 720) -> float:
    """Half peak-to-peak (N*m) of the roller's load torque over one magnet turn, quasi-static.

    The roller is at (0, p_y, -gap) and aligned with the local field (no lag).
    """
    th = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    p = np.array([0.0, p_y, -prm.gap])
    psi = umodel.roller_angle(th, 0.0, p, rpm_moment=prm.rpm_moment, umd_moment=prm.umd_moment,
                              drag=0.0, lag='none')
    t = umodel.load_torque(th, p, psi, rpm_moment=prm.rpm_moment, umd_moment=prm.umd_moment)
    return 0.5 * float(np.ptp(t))


def mismatch_drive(opts: SimOptions) -> SimOptions:
    """``opts`` with the mismatch scenario's real drive (:data:`MISMATCH_DRIVE`)."""
    return replace(opts, **MISMATCH_DRIVE)


#: Hz, the speeds of ``umd_calibrate --residual-speeds`` in the experiments' search calibration:
#: the controller node's search speeds (whole counts per sample of the 2000-count encoder at
#: 500 Hz, multiples of 0.25 Hz, up to its 2 Hz cap)
SEARCH_RESIDUAL_SPEEDS_HZ = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
#: s per speed-residual plateau in that calibration
SEARCH_RESIDUAL_HOLD = 16.0


def drive_calibration(truth: PhysicalParams, drive: dict[str, Any] | None = None, *,
                      residual_speeds: tuple[float, ...] = (),
                      residual_keep: tuple[str, ...] = ()) -> dict[str, Any]:
    """What ``umd_calibrate`` identifies on the mismatch drive with ``truth``'s motor, from a
    no-roller run of the calibration motion at the default sensors (its own noise seed);
    cached per motor. ``drive`` (SimOptions fields) replaces :data:`MISMATCH_DRIVE`, for
    diagnoses that take parts of the drive away. ``residual_speeds`` (Hz) adds the
    speed-residual part (``umd_calibrate --residual-speeds``, :data:`SEARCH_RESIDUAL_HOLD` s
    per plateau) and its table, measured with the observer that has ``truth``'s values of
    ``residual_keep`` (the beliefs' datasheet J and B); the rest is the same run, so the same
    values. Shared parameter names -> values."""
    drive = MISMATCH_DRIVE if drive is None else drive
    key = tuple(float(getattr(truth, k)) for k in (
        'sample_rate', 'torque_constant', 'rotor_inertia', 'viscous_friction',
        'winding_resistance', 'winding_inductance')) + (
            repr(sorted(drive.items())), tuple(residual_speeds), tuple(residual_keep))
    if key not in _DRIVE_CALIBRATIONS:
        from bags.calibrate import calibrate, simulate_run
        from rpm_calib.core import MotionConfig
        motion = MotionConfig(residual_speeds_hz=tuple(residual_speeds),
                              residual_hold=SEARCH_RESIDUAL_HOLD)
        run = simulate_run(truth, replace(SimOptions(seed=101), **drive), motion=motion)
        vals = calibrate(run, motion=motion, base=truth, keep=residual_keep).shared_values()
        _DRIVE_CALIBRATIONS[key] = {k: (tuple(v) if isinstance(v, list) else v)
                                    for k, v in vals.items()}
    return _DRIVE_CALIBRATIONS[key]


def mismatch_belief(truth: PhysicalParams) -> PhysicalParams:
    """The estimator's belief in the mismatch scenario (:data:`MISMATCH`), with the drive as
    its calibration identified it (:func:`drive_calibration`)."""
    return truth.replace(**{k: getattr(truth, k) * (1.0 + d) for k, d in MISMATCH.items()},
                         **drive_calibration(truth))


def make_cell(truth: PhysicalParams, index: int, *, mismatch: bool) -> CellSpec:
    if not mismatch:
        return CellSpec(truth, truth, 0.0, index)
    return CellSpec(truth, mismatch_belief(truth), MISMATCH_COGGING * coupling_amplitude(truth),
                    index)


#: the purposes of a cell's streams other than its current noise (:func:`cell_rng`)
STREAM_SLIP = 7     #: the phases of the truth's varying slip field
STREAM_DRAW = 14    #: a Monte-Carlo run's truth and belief (``acquisition.draw_run``)
STREAM_START = 16   #: the belief's start and gap offsets (:func:`unknown_start`)


def cell_rng(seed: int, index: int, purpose: int | None = None) -> np.random.Generator:
    """Cell ``index``'s random stream for ``purpose``; ``None`` is its current noise.

    The noise is ``default_rng([seed, index])``. Every other purpose takes a spawn key
    ``(purpose, index)``, which no seed list can equal: numpy pads a seed list with zeros to
    four words before it hashes it, so ``[seed, 14, 0]`` is the same stream as cell 14's noise
    ``[seed, 14]``, and such a list would correlate run 0's draws with cell 14's noise."""
    if purpose is None:
        return np.random.default_rng([seed, int(index)])
    return np.random.default_rng(np.random.SeedSequence(seed,
                                                        spawn_key=(int(purpose), int(index))))


def unknown_start(cell: CellSpec, seed: int, *, prior_half: float, gap_error: float
                  ) -> CellSpec:
    """``cell`` with the belief's start (the prior's centre) off the true start by an offset
    drawn uniform within +-``prior_half``, and the believed gap off the true gap by one within
    +-``gap_error``; the truth is unchanged. The draw depends only on ``seed`` and the cell's
    index, so it is the same however the cells are batched."""
    if prior_half == 0.0 and gap_error == 0.0:
        return cell
    rng = cell_rng(seed, cell.index, STREAM_START)
    dy = float(rng.uniform(-prior_half, prior_half))
    dz = float(rng.uniform(-gap_error, gap_error))
    belief = cell.belief.replace(umd_initial_position=cell.truth.umd_initial_position + dy,
                                 gap=cell.truth.gap + dz)
    return replace(cell, belief=belief)


def first_acquired(run: CellRun, label: str, i: int) -> int | None:
    """The first sample of cell ``i`` at which estimator ``label`` reports acquired (the
    hand-over), or None: it never does, or it does not acquire."""
    acq = run.acquired.get(label)
    idx = np.nonzero(acq[i])[0] if acq is not None else ()
    return int(idx[0]) if len(idx) else None


def stepout_limit(prm: PhysicalParams, p: Sequence[float] | Array) -> float | None:
    """Step-out frequency (rad/s) at roller position p, if the step-out model is available."""
    try:
        from umd_physics.stepout import StepoutModel
    except ImportError:  # pragma: no cover - optional
        return None
    return float(StepoutModel.from_params(prm).omega_c_at(np.asarray(p, dtype=float)))


def crlb_hook(spec: EstimatorSpec, prm: PhysicalParams, *, omega: float, duration: float,
              sim_options: SimOptions, flips: tuple[float, float] | None = None
              ) -> tuple[float | None, float | None]:
    """Cramer-Rao bounds on (p_y, p_z) (m) for one cell, if the estimator's module has one.

    Looks for ``crlb(params, *, omega, duration, sim_options, [flips,] **estimator_options)``
    in the module that registered the estimator; it returns the bound on p_y or an array
    (p_y, p_z). Returns (None, None) when there is none; p_z is None when not given or 0.
    """
    fn = BOUNDS.get(spec.name)
    cls = ESTIMATORS.get(spec.name)
    if fn is None and cls is not None:
        fn = getattr(importlib.import_module(cls.__module__), 'crlb', None)
    if fn is None:
        return None, None
    kw: dict[str, Any] = dict(omega=omega, duration=duration, sim_options=sim_options)
    if flips is not None:
        sig = inspect.signature(fn)
        if 'flips' in sig.parameters or any(
                p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
            kw['flips'] = flips
    val = np.asarray(fn(prm, **kw, **spec.options), dtype=float).reshape(-1)
    if val.size == 0:
        return None, None
    z = float(val[1]) if val.size > 1 and val[1] > 0.0 else None
    return float(val[0]), z


# --------------------------------------------------------------------------------- the runner
class _CellSimulator(Simulator):
    """Simulator with a per-cell cogging amplitude (N*m)."""

    def __init__(self, truth: list[PhysicalParams], options: SimOptions, *, cogging: Array,
                 magnet_path: Callable[[float], Array] | None,
                 slip_phase: Array | None = None) -> None:
        self._cog = None
        if np.any(cogging != cogging[0]):
            self._cog = np.asarray(cogging, dtype=float)
            options = replace(options, cogging_torque=float(np.max(cogging)))
        else:
            options = replace(options, cogging_torque=float(cogging[0]))
        super().__init__(truth, options, magnet_path=magnet_path)
        if slip_phase is not None:
            self.slip_phase = np.asarray(slip_phase, dtype=float)
        # always the vectorised path: the plain-float path of a one-cell chunk rounds
        # differently, and a cell's numbers must not depend on the chunk it runs in
        self._scalar_ok = False

    def cogging(self, theta: Array) -> Array:
        if self._cog is None:
            return super().cogging(theta)
        return self._cog * np.sin(self.options.cogging_order * theta)


@dataclass
class CellRun:
    """Recorded signals of one chunk, arrays (n, k) unless noted; per-estimator dicts."""

    t: Array                                  #: (k,), s
    p_true: Array                             #: (n, k, 3), m
    theta: Array                              #: true magnet angle, rad
    torque_true: Array                        #: true load torque on the shaft, N*m
    torque_est: Array                         #: DOB output, N*m
    command: Array                            #: Omega_des applied after each sample, rad/s
    coupled_true: NDArray[np.bool_]
    slips: NDArray[np.int64]                  #: (n,)
    p_est: dict[str, Array] = field(default_factory=dict)      #: label -> (n, k, 3)
    var: dict[str, Array] = field(default_factory=dict)        #: label -> (n, k, 3) diag cov
    valid: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    coupled_est: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    #: label -> (n, k) acquired flags, for estimators that acquire (absent otherwise)
    acquired: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    raw: dict[str, Array] = field(default_factory=dict)   #: measured theta, omega, effort
    cpu_s: float = 0.0
    #: with a stage: the magnet's position in world (n, k, 3) and the stage's travel-limit hits
    magnet: Array | None = None
    stage_limit_hits: int = 0


class _Noise:
    """Per-cell standard-normal streams, drawn in blocks."""

    def __init__(self, seed: int, indices: Sequence[int], block: int = 4096) -> None:
        self._rngs = [cell_rng(seed, int(i)) for i in indices]
        self._block = block
        self._buf = np.zeros((len(indices), 0))
        self._j = 0

    def draw(self) -> Array:
        if self._j >= self._buf.shape[1]:
            self._buf = np.stack([r.standard_normal(self._block) for r in self._rngs])
            self._j = 0
        z = self._buf[:, self._j]
        self._j += 1
        return z


def run_cells(cells: Sequence[CellSpec], *, duration: float,
              command: Callable[[float], Array],
              goal: Callable[[float], Array] | None = None,
              estimators: Sequence[EstimatorSpec] = (),
              controller: str | None = None, controller_options: dict[str, Any] | None = None,
              sim_options: SimOptions | None = None,
              magnet_path: Callable[[float], Array] | None = None,
              stage: Any = None, stage_start: Array | None = None,
              search: Any = None, seed: int = 0, record_every: int = 1, record_raw: bool = False,
              progress: Callable[[float], None] | None = None) -> CellRun:
    """Run the cells of one chunk in one batched Simulator, for ``duration`` s.

    Parameters
    ----------
    cells : sequence of CellSpec, length n
    command : callable
        ``t -> (n,)`` open-loop Omega_des (rad/s) applied after the sample at t; NaN hands the
        cell to the controller.
    goal : callable, optional
        ``t -> (n,)`` goal p_y (m) for the controller, NaN: none.
    estimators : sequence of EstimatorSpec
        All are fed the same samples and DOB output; the first drives the controller.
    controller : str, optional
        Name for :func:`umd_controller.pid.make_controller`.
    magnet_path : callable, optional
        ``t -> (n, 3)`` magnet centre in the world frame (m).
    stage : rpm_sim.stage.StageOptions, optional
        The magnet rides a simulated stage (instead of ``magnet_path``), commanded by the
        controller's ``last_stage`` (``follow``); the estimators and the controller are told
        the magnet's position at every sample, as the nodes are from ``rpm/pose``.
    stage_start : ndarray, shape (n, 3), optional
        Where the stage starts (world; default its home, the origin).
    search : umd_controller.search.SearchMotion, optional
        Search before control, the controller node's rule: a closed-loop cell whose first
        estimator reports ``acquired`` False (acquiring, or lost) runs this search motion
        instead of the controller's command, until it is acquired.
    record_raw : bool
        Also record the driver's measured angle, velocity and effort (``CellRun.raw``).
    progress : callable, optional
        Called with the fraction done, about 100 times over the run.
    """
    t_cpu = time.process_time()
    opts = sim_options or SimOptions()
    n = len(cells)
    truth = [c.truth for c in cells]
    belief = [c.belief for c in cells]
    carrier = None
    if stage is not None:
        from rpm_sim.stage import Stage
        carrier = Stage(stage, n, start=stage_start)
        magnet_path = carrier.path
        if opts.tube_half_length < stage.stage_travel:
            opts = replace(opts, tube_half_length=stage.stage_travel)
    sim = _CellSimulator(truth, replace(opts, current_noise=0.0),
                         cogging=np.array([c.cogging for c in cells]), magnet_path=magnet_path,
                         slip_phase=np.stack([cell_rng(seed, c.index, STREAM_SLIP).uniform(
                             0.0, 2.0 * math.pi, 3) for c in cells]))
    noise = _Noise(seed, [c.index for c in cells])
    sigma = opts.current_noise
    kt = truth[0].torque_constant
    dob = CellObservers([DobConfig.from_params(b) for b in belief])
    ests = [(s.label, make_estimator(s.name, belief, n, **s.options)) for s in estimators]
    ctl = None
    if controller is not None:
        from umd_controller.registry import make_controller
        ctl = make_controller(controller, n, params=belief, slip_factor=belief[0].slip_factor,
                              **(controller_options or {}))
    h = sim.h
    k_total = int(round(duration / h))
    m = (k_total + record_every - 1) // record_every
    run = CellRun(t=np.zeros(m), p_true=np.zeros((n, m, 3)), theta=np.zeros((n, m)),
                  torque_true=np.zeros((n, m)), torque_est=np.zeros((n, m)),
                  command=np.zeros((n, m)), coupled_true=np.zeros((n, m), bool),
                  slips=np.zeros(n, np.int64))
    for lab, _ in ests:
        run.p_est[lab] = np.zeros((n, m, 3))
        run.var[lab] = np.zeros((n, m, 3))
        run.valid[lab] = np.zeros((n, m), bool)
        run.coupled_est[lab] = np.zeros((n, m), bool)
    if record_raw:
        run.raw = {k: np.zeros((n, m)) for k in ('theta', 'omega', 'effort')}
    if carrier is not None:
        run.magnet = np.zeros((n, m, 3))
    mag = np.zeros((n, 3))
    cmd = np.zeros(n)
    goal3 = np.zeros((n, 3))
    tick = max(1, k_total // 100)
    diag = np.arange(3)
    for k in range(k_total):
        if carrier is not None:
            if ctl is not None and hasattr(ctl, 'last_stage'):
                carrier.command(ctl.last_stage)
            carrier.step(h)
        s = sim.step(cmd)
        effort = kt * (s.current + sigma * noise.draw()) if sigma > 0.0 else s.effort
        torque = dob.update(effort, s.omega, theta=s.theta)
        if carrier is not None:
            step_ = carrier.pos - mag
            mag = carrier.pos.copy()
            for _, est in ests:
                est.shift_magnet(step_)
        outs = [est.update(s.theta, s.omega, torque) for _, est in ests]
        open_cmd = np.broadcast_to(np.asarray(command(s.t), dtype=float), (n,))
        cmd = command_after_sample(
            open_cmd, lambda t=s.t: (np.broadcast_to(np.asarray(goal(t), dtype=float), (n,))
                                     if goal is not None else np.full(n, np.nan)),
            outs[0] if outs else None, ctl, dt=h, goal3=goal3,
            magnet=mag if carrier is not None else None)
        if search is not None and outs and outs[0].acquired is not None:
            looking = np.isnan(open_cmd) & ~np.asarray(outs[0].acquired, dtype=bool)
            cmd = np.where(looking, search.update(looking, h), cmd)
        if k % record_every == 0:
            j = k // record_every
            run.t[j] = s.t
            run.p_true[:, j] = s.p
            run.theta[:, j] = s.theta_true
            run.torque_true[:, j] = s.t_dis if not sim.drive_friction else (
                s.t_dis - sim.friction(s.omega_true, s.theta_true, sim.state.current))
            run.torque_est[:, j] = torque
            run.command[:, j] = cmd
            run.coupled_true[:, j] = s.coupled
            if run.magnet is not None:
                run.magnet[:, j] = mag
            if record_raw:
                run.raw['theta'][:, j], run.raw['omega'][:, j] = s.theta, s.omega
                run.raw['effort'][:, j] = effort
            for (lab, _), out in zip(ests, outs):
                run.p_est[lab][:, j] = out.p
                run.var[lab][:, j] = out.cov[:, diag, diag]
                run.valid[lab][:, j] = out.valid
                run.coupled_est[lab][:, j] = out.coupled
                if out.acquired is not None:
                    if lab not in run.acquired:
                        run.acquired[lab] = np.zeros((n, m), bool)
                    run.acquired[lab][:, j] = out.acquired
        if progress is not None and (k % tick == 0 or k == k_total - 1):
            progress((k + 1) / k_total)
    run.slips = sim.state.slips.copy()
    run.cpu_s = time.process_time() - t_cpu
    if carrier is not None:
        run.stage_limit_hits = carrier.limit_hits
    return run


# ----------------------------------------------------------------------------- parallel chunks
def split(items: Sequence[Any], jobs: int) -> list[list[Any]]:
    """Split into at most ``jobs`` contiguous, nearly equal, non-empty chunks.

    Under :func:`run_options` with ``chunk_cells = k > 0``, into at least ``ceil(n / k)``
    chunks (so no chunk has more than ``k`` items): the unit that ``--resume`` can skip.
    """
    k = _RUN.get().chunk_cells
    if k > 0:
        jobs = max(int(jobs), -(-len(items) // k))
    jobs = max(1, min(int(jobs), len(items)))
    bounds = np.linspace(0, len(items), jobs + 1).round().astype(int)
    return [list(items[a:b]) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


_SHARED: Any = None


def _init_worker(shared: Any) -> None:
    global _SHARED
    _SHARED = shared


def _call(payload: tuple[Callable[..., Any], int, Any]) -> tuple[int, Any]:
    fn, i, task = payload

    def report(frac: float) -> None:
        _SHARED[i] = frac
    return i, fn(task, report)


@dataclass(frozen=True)
class RunOptions:
    """Where and how :func:`run_chunks` runs the chunks of the current experiment.

    Attributes
    ----------
    out : Path or None
        Output directory; finished chunks stream to ``out/chunks/`` as they finish.
    resume : bool
        Reuse the chunks already in ``out/chunks/`` (same task, same function) instead of
        running them again.
    scheduler : str or None
        Address of a Dask distributed scheduler; None runs locally (``--jobs`` processes).
    chunk_cells : int
        Most cells per chunk (0: one chunk per job, the default); see :func:`split`.
    """

    out: Path | None = None
    resume: bool = False
    scheduler: str | None = None
    chunk_cells: int = 0


_RUN: contextvars.ContextVar[RunOptions] = contextvars.ContextVar('umd_run_options',
                                                                  default=RunOptions())


@contextlib.contextmanager
def run_options(options: RunOptions) -> Iterator[RunOptions]:
    """Make ``options`` apply to every :func:`run_chunks` call inside the ``with`` block."""
    token = _RUN.set(options)
    try:
        yield options
    finally:
        _RUN.reset(token)


class ChunkStore:
    """Finished chunks on disk, ``DIR/<key>.pkl``, each written atomically when it finishes.

    The key is a digest of the function's qualified name and the pickled task, so a chunk is
    reused by ``--resume`` only for exactly the same work; the task carries its cells, their
    seeds and every option, and a cell's result does not depend on the chunking.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self.root.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(fn: Callable[..., Any], task: Any) -> str:
        h = hashlib.sha256(f'{fn.__module__}.{fn.__qualname__}\n'.encode())
        h.update(pickle.dumps(task, protocol=4))
        return h.hexdigest()[:32]

    def path(self, key: str) -> Path:
        return self.root / f'{key}.pkl'

    def load(self, key: str) -> tuple[bool, Any]:
        """(True, result) if the chunk is stored intact, else (False, None)."""
        try:
            return True, pickle.loads(self.path(key).read_bytes())
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ValueError):
            return False, None

    def save(self, key: str, result: Any) -> None:
        tmp = self.root / f'.{key}.{os.getpid()}.tmp'
        tmp.write_bytes(pickle.dumps(result, protocol=4))
        os.replace(tmp, self.path(key))

    def clear(self) -> None:
        for f in self.root.glob('*.pkl'):
            f.unlink()


def run_chunks(fn: Callable[[Any, Callable[[float], None]], Any], tasks: Sequence[Any], *,
               jobs: int, progress: Progress | None = None) -> list[Any]:
    """``[fn(task, report) for task in tasks]``, over ``jobs`` processes, keeping the order.

    ``fn`` must be a module-level function; it calls ``report(fraction)`` to drive the bar.
    Under :func:`run_options` the chunks run on a Dask scheduler instead (``scheduler``), each
    finished chunk is saved at once (``out``), and stored chunks are reused (``resume``).
    """
    n = len(tasks)
    if n == 0:
        return []
    opts = _RUN.get()
    store = ChunkStore(opts.out / 'chunks') if opts.out is not None else None
    keys = [ChunkStore.key(fn, t) for t in tasks] if store is not None else []
    out: list[Any] = [None] * n
    todo = list(range(n))
    if store is not None and opts.resume:
        todo = []
        for i, k in enumerate(keys):
            ok, res = store.load(k)
            if ok:
                out[i] = res
            else:
                todo.append(i)
        note = getattr(progress, 'note', None)
        if callable(note) and len(todo) < n:
            note(f'resumed {n - len(todo)} of {n} chunk(s) from {store.root}')

    def done(i: int, res: Any) -> None:
        out[i] = res
        if store is not None:
            store.save(keys[i], res)

    skipped = n - len(todo)
    if opts.scheduler is not None and todo:
        from umd_run.experiments.cluster import run_on_dask
        run_on_dask(opts.scheduler, fn, [(i, tasks[i]) for i in todo], done=done,
                    progress=None if progress is None else (
                        lambda f: progress.update((skipped + f * len(todo)) / n)))
    elif (jobs <= 1 or len(todo) == 1) and todo:
        for j, i in enumerate(todo):
            def report(frac: float, j: int = j) -> None:
                if progress is not None:
                    progress.update((skipped + j + frac) / n)
            done(i, fn(tasks[i], report))
    elif todo:
        methods = mp.get_all_start_methods()
        ctx = mp.get_context('fork' if 'fork' in methods else 'spawn')
        shared = ctx.Array('d', n, lock=False)
        with ctx.Pool(min(jobs, len(todo)), initializer=_init_worker,
                      initargs=(shared,)) as pool:
            it = pool.imap_unordered(_call, [(fn, i, tasks[i]) for i in todo], chunksize=1)
            left = len(todo)
            while left:
                try:
                    i, res = it.next(timeout=0.25)
                except mp.TimeoutError:
                    pass
                else:
                    done(i, res)
                    shared[i] = 1.0
                    left -= 1
                if progress is not None:
                    progress.update((skipped + sum(shared)) / n)
    if progress is not None:
        progress.update(1.0)
    return out


class Progress:
    """A one-line progress bar on stderr (no dependency); silent when disabled."""

    def __init__(self, label: str, *, enabled: bool = True, width: int = 30,
                 stream: Any = None) -> None:
        self.label = label
        self.enabled = enabled
        self.width = width
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self._last = -1

    def update(self, frac: float) -> None:
        if not self.enabled:
            return
        frac = min(max(float(frac), 0.0), 1.0)
        pct = int(frac * 100)
        tty = getattr(self.stream, 'isatty', lambda: False)()
        if pct == self._last or (not tty and pct % 10 and pct != 100):
            return
        self._last = pct
        full = int(frac * self.width)
        bar = '#' * full + '.' * (self.width - full)
        el = time.monotonic() - self.t0
        end = '' if tty else '\n'
        self.stream.write(f'\r{self.label} [{bar}] {pct:3d}% {el:6.1f} s{end}')
        self.stream.flush()

    def note(self, text: str) -> None:
        """One line of information (resumed chunks, cluster size) unless disabled."""
        if self.enabled:
            self.stream.write(f'{self.label}: {text}\n')
            self.stream.flush()

    def close(self) -> None:
        tty = getattr(self.stream, 'isatty', lambda: False)()
        if self.enabled and self._last >= 0 and tty:
            self.stream.write('\n')
            self.stream.flush()


# ------------------------------------------------------------------------------------- output
def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def write_results(out: Path, payload: dict[str, Any]) -> Path:
    """Write ``out/results.json`` (NaN and inf become null)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / 'results.json'
    path.write_text(json.dumps(_jsonable(payload), indent=1) + '\n')
    return path


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, float]]
                 ) -> str:
    """Plain-text table; ``columns`` = (key, header, scale), numbers printed scaled."""
    heads = [h for _, h, _ in columns]
    body = []
    for r in rows:
        line = []
        for key, _, scale in columns:
            v = r.get(key)
            if v is None:
                line.append('-')
            elif isinstance(v, (bool, np.bool_)):
                line.append('yes' if v else 'no')
            elif isinstance(v, (int, np.integer)) and scale == 1:
                line.append(str(int(v)))
            elif isinstance(v, (int, float, np.floating, np.integer)):
                line.append(f'{float(v) * scale:.3g}')
            else:
                line.append(str(v))
        body.append(line)
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h)
              for i, h in enumerate(heads)]
    fmt = '  '.join('{:>%d}' % w for w in widths)
    lines = [fmt.format(*heads), fmt.format(*['-' * w for w in widths])]
    lines += [fmt.format(*b) for b in body]
    return '\n'.join(lines)


def plt() -> Any:
    """matplotlib.pyplot with the non-interactive Agg back end (imported lazily)."""
    os.environ.setdefault('MPLBACKEND', 'Agg')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as pyplot
    return pyplot


def downsample(x: Array, k: int = 400) -> slice:
    """A slice keeping about ``k`` points along the last axis."""
    return slice(None, None, max(1, x.shape[-1] // k))
