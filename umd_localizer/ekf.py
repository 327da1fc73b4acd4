"""Recursive localizer: an extended Kalman filter over the roller's state (the default).

Why this works where the per-sample fit of eq. 9 does not (``docs/physics.md`` §2-§4): the
filter uses the *shape* of the torque over time. Its process model contains

* the roller's own rotation, overdamped, c_r dpsi/dt = (m x B_M(p))_x, integrated exactly as
  the truth would be (so the non-uniform lag of §3 is modelled, not assumed constant);
* the rolling kinematics dp_y = -a dpsi (so the motion between samples is predicted from the
  encoder, and the slip factor a is estimated);
* the DOB's own discrete Q-filter applied to the model torque (§4), so the observer's phase lag
  is compared like with like instead of being read as a bearing error;
* nuisance states for what the estimator cannot know exactly: the coupling scale log(M m / M0 m0),
  the lag scale log((c_r / M m) / nominal), and a slowly varying torque bias (friction errors).

State x (10,): p_y, p_z, psi, y (model Q-filter output), A (its running block sum), ls, lc, a,
b, j. The last, j (N*m per rad/s^2), is an acceleration-proportional error of the DOB output: the
observer compensates the rotor's inertia from sampled current and velocity, and how the driver
samples its current relative to its own velocity loop leaves a residual j * dOmega/dt (measured
-0.17 J with the simulator's 5 kHz loop, unknown on a real drive), which a filter that does not
model it reads as position whenever the magnet accelerates. It enters the measurement times the
derivative of the low-passed block velocity and is learned online, like the friction bias b.
In 1-D mode p_z is known (the configured gap) and held with zero variance.

The measurement is the DOB torque averaged over blocks of ``block`` samples. The block sum A is
part of the state, so the measurement equation is linear and exact. Averaging removes the blue
noise that encoder quantisation puts on the DOB's J g Omega term while keeping the 2 Omega
signal; R follows from the configured current noise, plus a relative model-error term.

Coupling is monitored model-free, by the coherence of the 2 Omega torque component with the
encoder angle over a sliding window: when the roller steps out its torque beats against the
magnet and the lock-in averages out; the filter then stops updating, reports ``coupled =
False``, moves p_y at the middle of the rates a stepped-out roller can keep and lets its
variance grow until coherence returns. A spin faster than ``overspeed_factor`` times the
belief's step-out frequency is a step-out at once (the monitor needs seconds of statistics).
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams, check_fields, known_fields, param
from umd_physics.dipole import MU0_4PI, field_yz, inverse_powers
from umd_physics.drag import rotational_drag
from umd_physics.qfilter import q_coefficient
from umd_physics.stepout import EPS_C
from umd_localizer.base import LocalizerOutput
from umd_localizer.coherence import CoherenceMonitor

__all__ = ['EkfLocalizer', 'EkfOptions', 'IDX', 'magnet_steps']

Array = NDArray[np.float64]
IDX = {'py': 0, 'pz': 1, 'psi': 2, 'y': 3, 'A': 4, 'ls': 5, 'lc': 6, 'a': 7, 'b': 8, 'j': 9}
_D = 10
_NL = (0, 1, 2, 5, 6, 7)                       # states the nonlinear step depends on
_PERT = np.array([0, 1, 2, 3, 5, 6, 7, 8])     # states perturbed for the block Jacobian
_EPS = np.array([1e-6, 1e-6, 1e-5, 1e-7, 1e-5, 1e-5, 1e-8, 1e-7])
_EPS_MAT = np.zeros((len(_PERT), _D))
_EPS_MAT[np.arange(len(_PERT)), _PERT] = _EPS


@dataclass(frozen=True)
class EkfOptions:
    """The EKF's options, each declared once; the node declares them as ``ekf.<name>``."""

    block: int = param(15, 'samples', 'samples averaged per measurement update', 1, 10000)
    current_noise: float = param(3e-3, 'A', 'current-sense noise (rms per sample) assumed in R',
                                 0.0, 10.0)
    encoder_counts: int = param(2000, 'counts/rev', 'encoder resolution, for the quantisation '
                                'part of R (keep 2000 with a finer encoder: under the '
                                'mismatch truth that part also covers model error at '
                                '160-200 mm, docs/acquisition.md)', 4, 1 << 30)
    model_error: float = param(0.02, '-', 'relative model error of the torque (fraction of its '
                               '2 Omega amplitude), added to R', 0.0, 1.0)
    quantisation_r: str = param('white', '', "R's encoder-quantisation part: 'white' (its "
                                "per-block variance), or 'carrier' (its power at the 2 Omega "
                                'carrier: a moving average, far less at low speed; '
                                'docs/acquisition.md)', choices=('white', 'carrier'))
    model_error_floor: float = param(0.0, 'N*m', "absolute model error of the torque at the "
                                     "2 Omega carrier, added to R (what the drive's "
                                     'calibration leaves, docs/acquisition.md)', 0.0, 1.0)
    pattern_error: float = param(6.0, '-', "the encoder's quantisation pattern at speed, in "
                                 'R: this times J (2 Omega)^2 sigma_q |Q(2 Omega)|, the 2 Omega '
                                 "residual a real drive's cogging ripple leaves; 0 for a drive "
                                 'without cogging (docs/acquisition.md)', 0.0, 1e3)
    pattern_lock: float = param(0.0, 'counts/sample', "the pattern locks only near a whole "
                                'number of encoder counts per sample: this wide (e.g. 0.02) '
                                "in the running mean speed since the last transient; 0: "
                                'weigh it alike at every speed', 0.0, 0.5)
    pattern_unlocked: float = param(0.2, '-', 'with pattern_lock, the pattern away from a lock, '
                                    'as a fraction of its size at one (measured 0.15-0.27)',
                                    0.0, 1.0)
    substeps: int = param(2, '-', 'roller-rotation sub-steps per sample in the process model',
                          1, 1000)
    sigma_p0: float = param(1e-3, 'm', 'initial standard deviation of p_y', 0.0, 10.0)
    sigma_gap0: float = param(5e-3, 'm', 'initial standard deviation of the gap (2-D)', 0.0,
                              10.0)
    q_py: float = param(2e-9, 'm^2/s', 'process noise of p_y (and p_z in 2-D)', 0.0, 1.0)
    q_psi: float = param(1e-4, 'rad^2/s', 'process noise of the roller angle', 0.0, 1e3)
    q_ls: float = param(1e-6, '1/s', 'process noise of the log coupling scale', 0.0, 1e3)
    q_lc: float = param(1e-5, '1/s', 'process noise of the log lag constant', 0.0, 1e3)
    q_a: float = param(1e-12, 'm^2/rad^2/s', 'process noise of the slip factor', 0.0, 1.0)
    q_b: float = param(1e-12, 'N^2*m^2/s', 'process noise of the torque bias', 0.0, 1.0)
    sigma_b0: float = param(2e-5, 'N*m', 'initial standard deviation of the torque bias', 0.0,
                            1.0)
    sigma_j0: float = param(1e-5, 'kg*m^2', 'initial standard deviation of the DOB residual '
                            'inertia j', 0.0, 1.0)
    sigma_ls0: float = param(0.15, '-', "initial standard deviation of the log coupling "
                             "scale: how well |M| |m| K_t are known (in 2-D the gap's accuracy "
                             'rests on it, docs/acquisition.md)', 0.0, 10.0)
    sigma_lc0: float = param(0.3, '-', 'initial standard deviation of the log lag constant: '
                             'how well |M| |m| / eta are known', 0.0, 10.0)
    sigma_a0: float = param(0.1, '-', 'initial standard deviation of the slip factor, as a '
                            'fraction of it', 0.0, 10.0)
    q_j: float = param(0.0, 'kg^2*m^4/s', 'process noise of j', 0.0, 1.0)
    accel_tau: float = param(0.2, 's', "low-pass time constant of j's acceleration regressor",
                             0.0, 100.0, lo_open=True)
    coherence_window: float = param(1.0, 's', 'window of the coupling monitor', 0.0, 100.0,
                                    lo_open=True)
    coherence_low: float = param(0.25, '-', 'coupling monitor: stepped out below this '
                                 'coherence', 0.0, 1.0)
    coherence_high: float = param(0.5, '-', 'coupling monitor: coupled again above this '
                                  'coherence', 0.0, 1.0)
    accel_gate: float = param(2.0, 'rad/s', 'a block-mean velocity change above this is a '
                              'transient (updates held off)', 0.0, 1e4)
    holdoff: float = param(0.06, 's', 'updates held off after a transient', 0.0, 100.0)
    stepout_detect: bool = param(True, '', 'run the coupling (step-out) monitor')
    tube_half_length: float = param(0.25, 'm', 'the roller stays within |p_y| <= this', 0.0,
                                    10.0, lo_open=True)
    omega_min: float = param(3.0, 'rad/s', 'below this speed the torque carries no position '
                             'update', 0.0, 1e4)
    overspeed_factor: float = param(1.3, '-', "a block faster than this times the belief's "
                                    'step-out frequency at the estimate is a step-out, '
                                    'without waiting for the coupling monitor (0: off)', 0.0,
                                    1e3)
    bias_model: str = param('constant', '', "the torque bias b: 'constant', or 'direction' "
                            '(b sign(Omega): a Coulomb friction error, which flips with the '
                            'direction)', choices=('constant', 'direction'))
    compiled: bool = param(True, '', 'a one-cell filter runs each per-sample update through '
                           'the compiled kernel (numba; the same filter to rounding, ~6x less '
                           'CPU); false: the numpy path')

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> EkfOptions:
        """From estimator options; keys that are not EKF options are ignored."""
        return cls(**known_fields(cls, options))


def _per_cell(v: ArrayLike, n: int) -> Array:
    """A scalar or a per-cell value as a float array of shape (n,)."""
    a = np.asarray(v, dtype=float).reshape(-1)
    return a if a.size == n else np.full(n, a[0])


def _kernel_available() -> bool:
    """Whether numba compiled :mod:`umd_localizer.ekf_kernel` and no background warm-up is
    still loading it (imported on first use: numba's own import costs ~0.4 s, which batched
    users of the numpy path never pay)."""
    if _WARMING.is_set():
        return False
    from umd_localizer import ekf_kernel
    return ekf_kernel.AVAILABLE


#: set while a background warm-up loads the kernel: update() keeps the numpy path meanwhile
#: (the same filter to rounding) instead of waiting for numba's compile lock
_WARMING = threading.Event()


def warm_up_kernel_in_background(options: dict[str, Any]) -> threading.Thread | None:
    """Where the estimator's ``options`` have ``compiled`` on (an EKF or a bank of them),
    import numba and load (or compile) the kernel in a daemon thread. A node calls this at
    start-up, so that the ~1 s it takes (~6 s the first time after an install) overlaps its
    first samples instead of delaying them; until it is done, updates take the numpy path."""
    if not options.get('compiled'):
        return None

    def load() -> None:
        try:
            from umd_localizer import ekf_kernel
            ekf_kernel.warm_up()
        finally:
            _WARMING.clear()
    _WARMING.set()
    t = threading.Thread(target=load, name='ekf_kernel.warm_up', daemon=True)
    t.start()
    return t


def magnet_steps(current: Array, magnet: ArrayLike | None, k: int) -> Array | None:
    """The magnet's per-sample steps (k, 3) for ``run_sequence``, from its positions (k, 3) in
    world and the estimator's current one (1, 3); None when the magnet never leaves home."""
    if magnet is None:
        return None if not np.any(current) else np.zeros((k, 3))
    mag = np.asarray(magnet, dtype=float).reshape(-1, 3)
    if mag.shape[0] != k:
        msg = 'run_sequence: magnet must have one position per sample'
        raise ValueError(msg)
    if not np.any(mag) and not np.any(current):
        return None
    return np.diff(mag, axis=0, prepend=np.asarray(current, dtype=float).reshape(1, 3))


def _unit_fields(th: Array, ry: Array, rz: Array) -> tuple[Array, ...]:
    """Field of a unit magnet at angle th at (ry, rz), times 1/(mu0/4pi): (by, bz, inv3, inv5)."""
    inv3, inv5 = inverse_powers(ry, rz, np.sqrt)
    by, bz = field_yz(np.cos(th), np.sin(th), ry, rz, inv3, inv5)
    return by, bz, inv3, inv5


class EkfLocalizer:
    """Extended Kalman filter localizer, batched over cells.

    Parameters
    ----------
    params : list of PhysicalParams, length n
        The estimator's belief about the physics (it may differ from the truth).
    mode : {'1d', '2d'}
        '1d': p_y estimated, the gap known. '2d': p_y and the gap p_z estimated.
    block : int
        Samples averaged per measurement update.
    current_noise : float, A rms
        Current-sense noise assumed in R.
    encoder_counts : int
        Encoder counts per revolution, for the quantisation part of R.
    model_error : float
        Relative model error of the torque (fraction of its 2 Omega amplitude), added to R.
    substeps : int
        Roller-rotation sub-steps per sample in the process model.
    sigma_p0 : float, m
        Initial standard deviation of p_y (the start position is known to this).
    sigma_gap0 : float, m
        Initial standard deviation of the gap in 2-D mode.
    coherence_window : float, s
        Window of the coupling monitor.
    """

    name = 'ekf'

    def __init__(self, params: list[PhysicalParams], *, mode: str = '1d', **options: Any
                 ) -> None:
        if mode not in ('1d', '2d'):
            msg = f'parameter mode = {mode!r} must be 1d or 2d'
            raise ParameterError(msg)
        o = self.options = EkfOptions.from_options(options)
        self.n = n = len(params)
        self.mode = mode
        self.block = int(o.block)
        self.substeps = int(o.substeps)
        p0 = params[0]
        self.h = 1.0 / p0.sample_rate
        self._alpha = q_coefficient(p0.observer_cutoff, self.h)
        col = lambda f: np.array([f(p) for p in params], dtype=float)  # noqa: E731
        self._Mm = col(lambda p: MU0_4PI * p.rpm_moment * p.umd_moment)   # N*m*m^3
        cr = col(lambda p: rotational_drag(viscosity=p.fluid_viscosity, radius=p.umd_radius,
                                           film_thickness=p.film_thickness,
                                           slip_factor=p.slip_factor))
        self._kappa0 = self._Mm / cr                     # rad/s per unit normalised torque
        #: the belief's step-out frequency times |p|^3 (umd_physics.stepout.StepoutModel's
        #: coefficient, EPS_C |M| |m| mu0/4pi / c_r), rad/s * m^3
        self._omc = EPS_C * self._kappa0
        self._overspeed = float(o.overspeed_factor)
        #: cells spinning faster than overspeed_factor x their step-out frequency
        self._over = np.zeros(n, dtype=bool)
        self._gap = col(lambda p: p.gap)
        kt = p0.torque_constant
        # R: white current noise through Q, averaged over a block (low-frequency equivalent)
        # plus encoder quantisation entering through J g Omega_meas: over a block the velocity
        # differences telescope to the two boundary quantisation errors (sigma_q each)
        sig_q = 2.0 * math.pi / float(o.encoder_counts) / math.sqrt(12.0)
        jg = p0.rotor_inertia * p0.observer_cutoff
        #: the quantisation's boundary term, sigma^2 per boundary: the block noise is
        #: q_k - q_(k-1) (variance 2 r_quant, but moving-average: its power is
        #: 4 r_quant sin^2(w T_b / 2) at frequency w, nothing at DC), see :meth:`carrier_r`
        self._r_quant = (jg * sig_q / (self.block * self.h)) ** 2
        self._r_white = (kt * o.current_noise) ** 2 / self.block + o.model_error_floor ** 2
        #: the white-equivalent block variance (transients, re-alignment)
        self._r_noise = self._r_white + 2.0 * self._r_quant
        self._t_block = self.block * self.h
        self._carrier = o.quantisation_r == 'carrier'
        #: the quantisation pattern's amplitude per (rad/s)^2 at 2 Omega, J sigma_q, times
        #: pattern_error (its variance, a sinusoid's, is half its amplitude squared)
        self._pat = float(o.pattern_error) * p0.rotor_inertia * sig_q
        #: the lock detector: counts per sample per rad/s, the lock's width and the unlocked
        #: fraction, and the running mean |speed| over at most ~1 s since the last transient
        #: (trusted after 100 samples: its resolution is 1 / samples counts per sample)
        self._cps = self.h * float(o.encoder_counts) / (2.0 * math.pi)
        self._lock_w = float(o.pattern_lock)
        self._unlocked = float(o.pattern_unlocked)
        self._lock_mem = max(1.0, round(1.0 / (self.block * self.h)))
        self._lock_min = max(1.0, math.ceil(100.0 / self.block))
        self._w_lock = np.zeros(n)
        self._g = float(p0.observer_cutoff)
        self._model_error = float(o.model_error)
        qd = np.zeros(_D)
        qd[IDX['py']] = o.q_py
        qd[IDX['pz']] = o.q_py if mode == '2d' else 0.0
        qd[IDX['psi']] = o.q_psi
        qd[IDX['y']] = 1e-16
        qd[IDX['ls']], qd[IDX['lc']], qd[IDX['a']], qd[IDX['b']] = o.q_ls, o.q_lc, o.q_a, o.q_b
        qd[IDX['j']] = o.q_j
        self._Qc = qd                                    # per second
        self._sigma_p0, self._sigma_gap0 = float(o.sigma_p0), float(o.sigma_gap0)
        #: per-cell starting sigmas (a bank of filters seeds its hypotheses with its own)
        sp0 = options.get('cell_sigma_p0')
        if sp0 is not None:
            self._sigma_p0 = np.broadcast_to(np.asarray(sp0, dtype=float), (n,)).copy()
        sg0 = options.get('cell_sigma_gap0')
        if sg0 is not None:
            self._sigma_gap0 = np.broadcast_to(np.asarray(sg0, dtype=float), (n,)).copy()
        self._sigma_b0 = float(o.sigma_b0)
        self._sigma_j0 = float(o.sigma_j0)
        self._sigma_ls0, self._sigma_lc0 = float(o.sigma_ls0), float(o.sigma_lc0)
        self._sigma_a0 = float(o.sigma_a0)
        # j's regressor: d/dt of the block velocity low-passed with accel_tau; its quantisation
        # noise is about (1 - beta) sqrt(2) sigma_q / T_b^2
        t_b = self.block * self.h
        self._acc_beta = math.exp(-t_b / float(o.accel_tau))
        self._sigma_acc = (1.0 - self._acc_beta) * math.sqrt(2.0) * sig_q / t_b ** 2
        self._w_lp = np.full(n, np.nan)
        # the coupling monitor: coherence of the 2 Omega torque component with the angle
        self.monitor = CoherenceMonitor(n, h=self.h, block=self.block,
                                        window=o.coherence_window, low=o.coherence_low,
                                        high=o.coherence_high, enabled=bool(o.stepout_detect))
        self._since_gate = np.zeros(n)
        self._accel_gate = float(o.accel_gate)
        self._omega_min = float(o.omega_min)
        self._tube = float(o.tube_half_length)
        self._bias_dir = o.bias_model == 'direction'
        self._sgn = np.ones(n)
        #: an angle step between two updates this much (rad) longer than 1.5 x the measured
        #: speed's means samples were lost
        self._max_step = 0.5
        self._wabs = np.zeros(n)
        self._t_out = np.zeros(n)
        self._holdoff = max(1, int(math.ceil(o.holdoff / (self.h * self.block))))
        self._wsum = np.zeros(n)
        self._wprev = np.full(n, np.nan)
        self._gate = np.full(n, self._holdoff)
        self._zsum = np.zeros(n)
        self._zcnt = np.zeros(n)
        self._zlast = np.zeros(n)
        self._a0 = col(lambda p: p.slip_factor)
        self._py0 = col(lambda p: p.umd_initial_position)
        #: the magnet's displacement from its home in world (a known input, shift_magnet)
        self.magnet = np.zeros((n, 3))
        self.x = np.zeros((n, _D))
        self.P = np.zeros((n, _D, _D))
        self._th_prev: Array | None = None
        #: the compiled kernel's configuration vector (built on first use, _kernel_pack)
        self._kc: Array | None = None
        self._kc_rep: Array | None = None
        #: update() runs the compiled kernel for at most this many cells (1: a lone filter;
        #: the acquisition bank of one cell sets its number of hypotheses); larger batches,
        #: the experiments', keep the numpy path
        self.kernel_max_cells = 1
        self._have_y = np.zeros(n, dtype=bool)
        self._count = 0
        self.amp = np.full(n, np.nan)
        #: the last block's innovation y, its variance S and the gain K (filterpy's names)
        self.y = np.zeros(n)
        self.S = np.ones(n)
        self.K = np.zeros((n, _D))
        #: the normalised innovation squared y^2/S of the updates, averaged over ``nis_window``
        #: s (1 when the model explains the torque)
        self.nis = np.ones(n)
        self._nis_beta = math.exp(-self.h * self.block / float(options.get('nis_window', 3.0)))
        #: the cells whose measurement update ran in the last completed block
        self.updated = np.zeros(n, dtype=bool)
        #: True right after a sample that completed a block (the update ran)
        self.block_done = False

    @property
    def coupled(self) -> NDArray[np.bool_]:
        """The monitor's coupling state, shape (n,)."""
        return self.monitor.coupled

    @property
    def coherence(self) -> Array:
        """The monitor's coherence, shape (n,)."""
        return self.monitor.coherence

    # ----------------------------------------------------------------- model
    @staticmethod
    def _step_out_frequency(omc: Array, py: Array, pz: Array) -> Array:
        """Omega_c at (p_y, p_z) from its coefficient ``omc`` = Omega_c |p|^3 (rad/s)."""
        r2 = py * py + pz * pz
        return omc / (r2 * np.sqrt(r2))

    @staticmethod
    def _slip_rate_fraction(w: Array, omc: Array, py: Array, pz: Array) -> Array:
        """The fastest mean rate a stepped-out roller can keep, as a fraction of |Omega| = w.

        Below its step-out frequency Omega_c the roller may follow anywhere up to the magnet's
        rate. Above it, it slips, and its mean rate is Adler's w - sqrt(w^2 - Omega_c^2), which
        falls as the magnet speeds up (about Omega_c^2 / 2w far above). The bound is twice
        that (so the mid-guess, half the bound, is Adler's rate), never above w."""
        wc = EkfLocalizer._step_out_frequency(omc, py, pz)
        with np.errstate(divide='ignore', invalid='ignore'):
            q = np.where(w > wc, wc / np.maximum(w, 1e-300), 1.0)
            f = 2.0 * (1.0 - np.sqrt(1.0 - q * q))
        return np.where(w > wc, np.minimum(f, 1.0), 1.0)

    def _roller_eq_angle(self, th: Array, py: Array, pz: Array) -> Array:
        by, bz, _, _ = _unit_fields(th, py, pz)
        return np.arctan2(bz, by)

    def _start(self, th: Array, torque: Array) -> None:
        x = self.x
        x[:, IDX['py']] = self._py0
        x[:, IDX['pz']] = -self._gap
        x[:, IDX['psi']] = self._roller_eq_angle(th, x[:, 0], x[:, 1])
        x[:, IDX['a']] = self._a0
        x[:, IDX['ls']] = x[:, IDX['lc']] = x[:, IDX['b']] = 0.0
        x[:, IDX['A']] = 0.0
        x[:, IDX['y']] = np.where(np.isfinite(torque), torque, 0.0)
        self._have_y = np.isfinite(torque)
        sd = np.zeros((self.n, _D))
        sd[:, IDX['py']] = self._sigma_p0
        sd[:, IDX['pz']] = self._sigma_gap0 if self.mode == '2d' else 0.0
        sd[:, IDX['psi']] = 0.3
        sd[:, IDX['y']] = 1e-4
        sd[:, IDX['ls']] = self._sigma_ls0
        sd[:, IDX['lc']] = self._sigma_lc0
        sd[:, IDX['a']] = self._sigma_a0 * float(np.mean(self._a0))
        sd[:, IDX['b']] = self._sigma_b0
        sd[:, IDX['j']] = self._sigma_j0
        self.P[:] = 0.0
        self.P[:, range(_D), range(_D)] = sd**2

    def _nonlinear(self, xs: Array, th0: Array, th1: Array) -> tuple[Array, Array, Array, Array]:
        """Propagate (p_y, p_z, psi) over one sample and return the new load torque.

        xs : (..., 6) with columns p_y, p_z, psi, ls, lc, a; th0, th1 broadcastable (...,).
        Returns p_y+, p_z+, psi+, T+ (model load torque on the shaft at th1, before Q).
        """
        py, pz, psi = xs[..., 0], xs[..., 1], xs[..., 2]
        ls, lc, a = xs[..., 3], xs[..., 4], xs[..., 5]
        kappa = self._kappa0[:, None] * np.exp(-lc) if xs.ndim == 3 else \
            self._kappa0 * np.exp(-lc)
        ns = self.substeps
        dt = 1.0 / ns
        for j in range(ns):
            th = th0 + (th1 - th0) * ((j + 0.5) * dt)
            by, bz, _, _ = _unit_fields(th, py, pz)
            c, s = np.cos(psi), np.sin(psi)
            g = c * bz - s * by                  # (u x b)_x for unit moments
            stiff = np.maximum(c * by + s * bz, 0.0)
            dpsi = self.h * dt * kappa * g / (1.0 + self.h * dt * kappa * stiff)
            psi = psi + dpsi
            py = py - a * dpsi
        # load torque at th1: -(M x B_m(-p))_x for unit moments, scaled by Mm e^ls
        cy, cz, _, _ = _unit_fields(psi, py, pz)   # the roller's field at the magnet (even in r)
        my_, mz_ = np.cos(th1), np.sin(th1)
        mm = self._Mm[:, None] if xs.ndim == 3 else self._Mm
        t = -(my_ * cz - mz_ * cy) * mm * np.exp(ls)
        return py, pz, psi, t

    # ----------------------------------------------------------------- API
    def tube_bounds(self) -> tuple[Array, Array]:
        """The tube's ends relative to the magnet (its ends are fixed in world), (n,) each."""
        return -self._tube - self.magnet[:, 1], self._tube - self.magnet[:, 1]

    def shift_magnet(self, d: ArrayLike) -> None:
        """The magnet moved by ``d`` (n, 3) or (3,) in world (m) since the last sample: the
        roller's position relative to it moves by -d (a known input of the process model;
        every finite-difference copy moves alike, so the block's Jacobian is unchanged). Before
        the first sample it moves the prior's centre, which is given in world."""
        d = np.broadcast_to(np.asarray(d, dtype=float), (self.n, 3))
        self.magnet = self.magnet + d
        if self._th_prev is None:
            self._py0 = self._py0 - d[:, 1]
            self._gap = self._gap + d[:, 2]
            return
        self._X[:, :, IDX['py']] -= d[:, 1, None]
        self._X[:, :, IDX['pz']] -= d[:, 2, None]

    def notify_gap(self, mask: ArrayLike, seconds: float) -> None:
        """Joint states were missing: inflate the covariance by the elapsed process noise, and
        re-synchronise the model's Q-filter with the next measurement."""
        m = np.broadcast_to(np.asarray(mask, dtype=bool), (self.n,))
        q = np.diag(self._Qc * float(seconds))
        q[IDX['psi'], IDX['psi']] += 1.0
        self.P[m] += q
        self._have_y[m] = False

    def update(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike) -> LocalizerOutput:
        if self.n <= self.kernel_max_cells and self.options.compiled and _kernel_available():
            return self._update_compiled(theta, omega, torque)
        n = self.n
        th = np.broadcast_to(np.asarray(theta, dtype=float), (n,)).copy()
        tau = np.broadcast_to(np.asarray(torque, dtype=float), (n,)).copy()
        om = np.broadcast_to(np.asarray(omega, dtype=float), (n,))
        if self._th_prev is None:
            self._start(th, tau)
            self._th_prev = th
            self._begin_block()
            return self._output()
        # a step longer than the measured speed explains (by more than _max_step) means lost
        # samples; a fixed bound alone would take every sample above 250 rad/s for a gap
        jump = np.abs(th - self._th_prev) > self._max_step + 1.5 * self.h * np.abs(
            np.nan_to_num(om))
        if jump.any():
            self._jump(jump, self._th_prev, th)
        if self._bias_dir:
            self._sgn = np.sign(om)
        self._propagate(self._th_prev, th)
        self._th_prev = th
        have = np.isfinite(tau)
        resync = have & ~self._have_y
        if resync.any():   # the DOB restarted (or first torque): align the model's Q state
            self._X[resync, :, IDX['y']] += (tau[resync] - self._X[resync, 0, IDX['y']])[:, None]
            self._resync |= resync
        self._have_y |= have
        e2 = np.exp(-2j * th)
        self.monitor.add(tau, e2, have)
        self._zsum += np.where(have, tau, 0.0)
        self._zcnt += have
        self._zlast = np.where(have, tau, self._zlast)
        self._wsum += om
        self._count += 1
        self.block_done = self._count % self.block == 0
        if self.block_done:
            self.predict()
            self._correct()
            self._begin_block()
        return self._output()

    def _update_compiled(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike
                         ) -> LocalizerOutput:
        """:meth:`update` through the compiled kernel: pack, one sample per cell, unpack."""
        from umd_localizer import ekf_kernel as kern
        n = self.n
        started = self._th_prev is not None
        c, s, x, P, X = self._kernel_pack()
        one = [_per_cell(v, n).reshape(n, 1) for v in (theta, omega, torque)]
        p, cov, coupled, valid, _ = kern.run_kernel_cells(c, s, x, P, X, *one,
                                                          np.zeros((n, 1)))
        self._kernel_unpack(s, x, P, X)
        self.block_done = started and self._count % self.block == 0
        return LocalizerOutput(p=p[:, 0], cov=cov[:, 0], coupled=coupled[:, 0],
                               valid=valid[:, 0])

    def _jump(self, mask: Array, th0: Array, th1: Array) -> None:
        """The angle jumped (samples were lost): dead-reckon across the gap.

        While coupled the roller turns once per magnet turn, so p_y moves by a * (th1 - th0);
        the roller's phase is re-set to the field's and the uncertainty grows with the jump.
        """
        d = np.where(mask, th1 - th0, 0.0)
        X = self._X
        lo, hi = self.tube_bounds()
        X[mask, :, IDX['py']] = np.clip(X[mask, :, IDX['py']]
                                        + (X[mask, :, IDX['a']] * d[mask, None]),
                                        lo[mask, None], hi[mask, None])
        eq = self._roller_eq_angle(th1, X[:, 0, IDX['py']], X[:, 0, IDX['pz']])
        X[mask, :, IDX['psi']] = eq[mask, None]
        self.P[mask, IDX['py'], IDX['py']] += (0.1 * self._a0[mask] * d[mask]) ** 2 + 1e-8
        self.P[mask, IDX['psi'], :] = 0.0
        self.P[mask, :, IDX['psi']] = 0.0
        self.P[mask, IDX['psi'], IDX['psi']] = 0.3
        self._have_y[mask] = False

    def _begin_block(self) -> None:
        """Start a block: the mean and one finite-difference copy per state (not A)."""
        x = self.x
        x[:, IDX['A']] = 0.0
        X = np.repeat(x[:, None, :], len(_PERT) + 1, axis=1)        # (n, K, D)
        X[:, 1:, :] += _EPS_MAT[None, :, :]
        self._X = X
        self._resync = np.zeros(self.n, dtype=bool)

    def _propagate(self, th0: Array, th1: Array) -> None:
        """Advance every copy by one sample (vectorised over cells and copies)."""
        X = self._X
        xs = X[..., _NL]
        py, pz, psi, t = self._nonlinear(xs, th0[:, None], th1[:, None])
        al = self._alpha
        if self.mode == '1d':
            pz = X[..., IDX['pz']]
        if not self.coupled.all():
            # stepped out: the roller no longer follows the field and turns at an unknown
            # average rate between 0 and the fastest it can keep (the magnet's below its
            # step-out frequency, twice Adler's slip rate above it); move p_y at the middle of
            # that range instead of dead-reckoning full speed
            held = ~self.coupled[:, None]
            d = (th1 - th0)[:, None]
            f = self._slip_rate_fraction(np.abs(d) / self.h, self._omc[:, None],
                                         X[..., IDX['py']], X[..., IDX['pz']])
            half = X[..., IDX['py']] + 0.5 * X[..., IDX['a']] * d * f
            self._wabs += np.where(self.coupled, 0.0, np.abs(th1 - th0) * (f[:, 0] - 1.0))
            py = np.where(held, half, py)
            pz = np.where(held, X[..., IDX['pz']], pz)
        lo, hi = self.tube_bounds()
        py = np.clip(py, lo[:, None], hi[:, None])
        X[..., IDX['py']], X[..., IDX['pz']], X[..., IDX['psi']] = py, pz, psi
        self._wabs += np.abs(th1 - th0)
        y = al * X[..., IDX['y']] + (1.0 - al) * (t + X[..., IDX['b']] * self._sgn[:, None])
        X[..., IDX['y']] = y
        X[..., IDX['A']] += y
        amp = np.abs(t[:, 0])
        self.amp = np.where(np.isnan(self.amp), amp, np.maximum(0.999 * self.amp, amp))

    def predict(self) -> None:
        """The block's prediction step: x is the mean propagated over the block (copy 0) and
        P = F P F^T + Q, with F from the finite-difference copies' spread."""
        X = self._X
        n = self.n
        F = np.zeros((n, _D, _D))
        dif = (X[:, 1:, :] - X[:, :1, :]) / _EPS[None, :, None]      # (n, K-1, D)
        F[:, :, _PERT] = dif.transpose(0, 2, 1)
        F[:, IDX['j'], IDX['j']] = 1.0   # j does not enter the dynamics
        if self._resync.any():   # the Q state was re-aligned to a measurement: forget y
            F[self._resync, IDX['y'], :] = 0.0
        self.x = X[:, 0, :].copy()
        q = np.broadcast_to(self._Qc * self.h * self.block, (n, _D)).copy()
        q[self._resync, IDX['y']] += self._r_noise * self.block
        if not self.coupled.all():
            # stepped out for T s at a speed uniform in [0, v], v = a |Omega|: the offset from
            # the mid-speed guess has sigma = v T / sqrt(12), so d(sigma^2)/dt = v^2 T / 6
            out = ~self.coupled
            dt_b = self.h * self.block
            self._t_out = np.where(out, self._t_out + dt_b, 0.0)
            v = self._a0 * self._wabs / dt_b
            q[out, IDX['py']] += (v[out] ** 2) * self._t_out[out] / 6.0 * dt_b + 1e-9 * dt_b
        else:
            self._t_out = np.zeros(n)
        self._wabs = np.zeros(n)
        self.F, self.Q = F, q                  #: the block's Jacobian and (diagonal) Q
        self.P = F @ self.P @ F.transpose(0, 2, 1)
        self.P[:, range(_D), range(_D)] += q

    def _correct(self) -> None:
        n = self.n
        cnt = self._zcnt
        ok = cnt > 0
        z = np.where(ok, self._zsum / np.maximum(cnt, 1), 0.0)
        nb = float(self.block)
        wmean = self._wsum / nb
        # the regressor of j: the derivative of a low-passed block velocity (time constant
        # accel_tau), so the encoder's quantisation, which also enters the DOB's own output,
        # is averaged out of it instead of being fitted (a raw block difference would be)
        prev = self._w_lp
        beta = self._acc_beta
        self._w_lp = np.where(np.isfinite(prev), beta * prev + (1.0 - beta) * wmean, wmean)
        known = np.isfinite(self._w_lp) & np.isfinite(prev)
        acc = np.where(known, (self._w_lp - prev) / (nb * self.h), 0.0)
        # H = e_A / block + acc e_j: the block mean of the model's Q output plus the DOB's
        # acceleration residual
        hv = np.zeros((n, _D))
        hv[:, IDX['A']] = 1.0 / nb
        hv[:, IDX['j']] = acc
        zhat = self.x[:, IDX['A']] / nb + self.x[:, IDX['j']] * acc
        pa = np.einsum('nij,nj->ni', self.P, hv)               # P H^T, (n, D)
        r_c, r_block = self.carrier_r(wmean, lock=self._lock_factor())
        r = (r_c + (self._model_error * self.amp) ** 2
             + (self.x[:, IDX['j']] * self._sigma_acc) ** 2)
        s = np.einsum('ni,ni->n', hv, pa) + r
        innov = z - zhat
        if self._lock_w > 0.0:     # the running mean |speed| since the last transient
            k = np.minimum(self._since_gate + 1.0, self._lock_mem)
            self._w_lock = np.where(np.isfinite(wmean), np.where(
                k <= 1.0, np.abs(wmean), self._w_lock + (np.abs(wmean) - self._w_lock) / k),
                self._w_lock)
        # gate: the discrete DOB is inexact while the motor accelerates hard (start, reversal);
        # skip those blocks and a hold-off after them, then re-align the model's Q state.
        jump = np.abs(wmean - self._wprev) > self._accel_gate
        self._wprev = wmean
        self._wsum = np.zeros(n)
        self._gate = np.where(jump | ~np.isfinite(wmean), self._holdoff, self._gate - 1)
        # a reversal flips the lag, and so the 2 Omega phase: restart the coherence statistics
        self.monitor.restart(jump)
        gated = self._gate > 0
        self._since_gate = np.where(gated, 0.0, self._since_gate + 1.0)
        realign = self._gate == 0
        if realign.any():
            self.x[realign, IDX['y']] = self._zlast[realign]
            self.P[realign, IDX['y'], :] = 0.0
            self.P[realign, :, IDX['y']] = 0.0
            self.P[realign, IDX['y'], IDX['y']] = self._r_noise * self.block + 1e-7
        live = ok & ~gated & ~realign
        # coherence statistics from live blocks of a spinning magnet only (transients would
        # swamp the variance; at rest nothing rotates, so nothing can step out: hold the state)
        spinning = np.abs(wmean) > self._omega_min
        back = self.monitor.end_block(z, cnt, live=live, spinning=spinning,
                                      since_transient_s=self._since_gate * nb * self.h)
        if self._overspeed > 0.0 and self.monitor.enabled:
            # faster than the step-out frequency at the estimate (the belief's, with a margin
            # for its error): the roller cannot follow. The monitor needs seconds of statistics
            # to see it; an over-speed burst is shorter. Once the speed is back below, the
            # roller locks again at once: that is a re-coupling (the bank re-acquires)
            wc = self._step_out_frequency(self._omc, self.x[:, IDX['py']], self.x[:, IDX['pz']])
            fast = spinning & (np.abs(wmean) > self._overspeed * wc)
            # ... once the slow-down's transient has passed the monitor's hold-off (0.3 s):
            # the observer's output right after it would weigh the re-seeded hypotheses
            settled = self._since_gate * nb * self.h >= self.monitor.HOLDOFF
            over = fast | (self._over & ~settled)
            ended = self._over & ~over
            self.monitor.force(out=over, back=ended)
            back = (back & ~over) | ended
            self._over = over
        if back.any():   # re-acquire: the model's roller may have slipped meanwhile
            self.x[back, IDX['psi']] = self._roller_eq_angle(
                self._th_prev[back], self.x[back, IDX['py']], self.x[back, IDX['pz']])
            self.P[back, IDX['psi'], :] = 0.0
            self.P[back, :, IDX['psi']] = 0.0
            self.P[back, IDX['psi'], IDX['psi']] = 0.3
        self.kf_update(innov, hv, r, live & self.coupled & spinning, pht=pa, s=s,
                       s_nis=s + (r_block - r_c))
        # reset the block accumulator
        self.x[:, IDX['A']] = 0.0
        self.P[:, IDX['A'], :] = 0.0
        self.P[:, :, IDX['A']] = 0.0
        self._zsum = np.zeros(n)
        self._zcnt = np.zeros(n)
        self.P = 0.5 * (self.P + self.P.transpose(0, 2, 1))

    def _lock_factor(self) -> Array | None:
        """With ``pattern_lock``, the pattern's amplitude factor per cell: 1 at a whole number
        of counts per sample, ``pattern_unlocked`` away from one (Gaussian in the distance, of
        the lock's width), and 1 until the running mean speed is long enough to tell."""
        if self._lock_w <= 0.0:
            return None
        cps = self._w_lock * self._cps
        d = np.abs(cps - np.round(cps))
        u = self._unlocked
        f = u + (1.0 - u) * np.exp(-(d / self._lock_w) ** 2)
        return np.where(self._since_gate >= self._lock_min, f, 1.0)

    def carrier_r(self, omega: ArrayLike, lock: ArrayLike | None = None
                  ) -> tuple[Array, Array]:
        """The block measurement's noise variance at the 2 Omega carrier, and per block.

        The current noise is white (``r_white``). The encoder's quantisation enters the block
        mean as q_k - q_(k-1), the two boundaries' errors: per block its variance is
        2 r_quant, but its power at frequency w is 4 r_quant sin^2(w T_b / 2), and the
        position is carried by the 2 Omega component. So the filter's R takes the power at
        w = 2 Omega, 2 r_quant * 2 sin^2(Omega T_b): at 1 Hz 0.07 of the per-block variance,
        at 4 Hz 0.93. Its NIS is judged against the per-block variance (second output).
        With ``quantisation_r = 'white'`` (the default) both are the per-block variance.
        ``pattern_error`` adds to the first the pattern a drive's speed ripple makes of the
        quantisation at speed; not to the second, so that its weight does not dull the NIS
        that declares ``lost`` (with it there, a step-out in the long run went unnoticed).
        ``lock`` scales the pattern's amplitude (:meth:`_lock_factor`).
        """
        w = np.asarray(omega, dtype=float)
        fq = (np.where(np.isfinite(w), 2.0 * np.sin(w * self._t_block) ** 2, 1.0)
              if self._carrier else np.ones_like(w))
        pat = np.zeros_like(w)
        if self._pat > 0.0:
            w2 = np.where(np.isfinite(w), 2.0 * w, 0.0)
            pat = (self._pat * w2 * w2 * self._g / np.sqrt(self._g ** 2 + w2 * w2)) ** 2 / 2.0
            if lock is not None:
                pat = pat * np.asarray(lock, dtype=float) ** 2
        return (self._r_white + 2.0 * self._r_quant * fq + pat,
                np.broadcast_to(self._r_noise, np.shape(w)))

    def kf_update(self, y: Array, H: Array, R: Array, mask: NDArray[np.bool_], *, pht: Array,
                  s: Array, s_nis: Array | None = None) -> None:
        """The measurement update (filterpy's names), for the cells in ``mask``.

        y : (n,) innovation z - H x;  H : (n, D);  R : (n,) measurement variance;
        pht : (n, D) P H^T and s : (n,) S = H P H^T + R, both from the predicted covariance;
        s_nis : (n,) the innovation's variance the NIS is judged against (default ``s``).
        K = P H^T / S, x += K y, and the Joseph form P = (I - K H) P (I - K H)^T + K R K^T,
        which stays symmetric positive semi-definite.
        """
        n = self.n
        gain = pht / s[:, None]
        self.y, self.S, self.K = y, s, gain
        self.updated = np.asarray(mask, dtype=bool).copy()
        b = self._nis_beta
        sn = s if s_nis is None else s_nis
        self.nis = np.where(self.updated, b * self.nis + (1.0 - b) * y * y / sn, self.nis)
        dx = gain * np.where(mask, y, 0.0)[:, None]
        self.x += dx
        ikh = np.broadcast_to(np.eye(_D), (n, _D, _D)).copy()
        ikh -= gain[:, :, None] * H[:, None, :]
        pj = ikh @ self.P @ ikh.transpose(0, 2, 1) + R[:, None, None] * (
            gain[:, :, None] * gain[:, None, :])
        self.P = np.where(mask[:, None, None], pj, self.P)

    #: per-cell arrays whose first axis is not the cell axis
    _NOT_CELLS = frozenset({'_Qc', '_kc'})

    def select(self, idx: ArrayLike) -> None:
        """Keep the cells ``idx`` (indices; repeats copy a cell): every per-cell array of the
        filter and of its coupling monitor is indexed, so the filter continues as if it had
        been built with those cells. Call it after a completed block (``block_done``)."""
        idx = np.asarray(idx, dtype=int)
        n = self.n
        for obj in (self, self.monitor):
            for name, v in list(vars(obj).items()):
                if (isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n
                        and name not in self._NOT_CELLS):
                    setattr(obj, name, v[idx].copy())
        self.n = int(idx.size)

    def reseed(self, mask: ArrayLike, p_y: ArrayLike, sigma_py: ArrayLike,
               gap: ArrayLike | None = None, sigma_gap: ArrayLike | None = None) -> None:
        """Restart the position of the cells in ``mask`` at ``p_y`` (and, in 2-D, the gap) with
        the given standard deviations, keeping their nuisance states (coupling and lag scales,
        slip, bias) and those states' variances; the position's correlations are dropped.
        Call it between samples, after a completed block (``block_done``)."""
        m = np.broadcast_to(np.asarray(mask, dtype=bool), (self.n,))
        if not m.any() or self._th_prev is None:
            return
        x, P = self.x, self.P
        x[m, IDX['py']] = np.broadcast_to(np.asarray(p_y, dtype=float), (self.n,))[m]
        sp = np.broadcast_to(np.asarray(sigma_py, dtype=float), (self.n,))[m]
        idx = [IDX['py'], IDX['psi']]
        if self.mode == '2d' and gap is not None:
            x[m, IDX['pz']] = -np.broadcast_to(np.asarray(gap, dtype=float), (self.n,))[m]
            idx.append(IDX['pz'])
        for i in idx:
            P[m, i, :] = 0.0
            P[m, :, i] = 0.0
        P[m, IDX['py'], IDX['py']] = sp ** 2
        if self.mode == '2d' and sigma_gap is not None:
            P[m, IDX['pz'], IDX['pz']] = np.broadcast_to(
                np.asarray(sigma_gap, dtype=float), (self.n,))[m] ** 2
        x[m, IDX['psi']] = self._roller_eq_angle(self._th_prev, x[:, IDX['py']],
                                                 x[:, IDX['pz']])[m]
        P[m, IDX['psi'], IDX['psi']] = 0.3
        self._begin_block()

    # ------------------------------------------------------- whole sequences
    def run_sequence(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike,
                     gap_s: ArrayLike | None = None, magnet: ArrayLike | None = None
                     ) -> LocalizerOutput:
        """:meth:`notify_gap` (where ``gap_s[j] > 0``, seconds) then :meth:`update`, for every
        sample j of one cell; returns the k outputs stacked (p (k, 3), cov (k, 3, 3), ...).
        ``magnet`` (k, 3): the magnet's position in world at each sample (a moving magnet:
        :meth:`shift_magnet` before each update; the per-sample path).

        With ``n == 1`` and numba installed this runs the compiled port
        (:mod:`umd_localizer.ekf_kernel`, ~100x faster than the numpy path, same results to
        rounding); otherwise it loops over :meth:`update`. The filter's state afterwards is the
        same either way, so calls can be mixed.
        """
        th = np.asarray(theta, dtype=float).reshape(-1)
        w = np.asarray(omega, dtype=float).reshape(-1)
        tq = np.asarray(torque, dtype=float).reshape(-1)
        gaps = np.zeros(th.size) if gap_s is None else np.asarray(gap_s, dtype=float).reshape(-1)
        if not (th.size == w.size == tq.size == gaps.size):
            msg = 'run_sequence: theta, omega, torque and gap_s must have the same length'
            raise ValueError(msg)
        from umd_localizer import ekf_kernel as kern
        steps = magnet_steps(self.magnet, magnet, th.size)
        if self.n != 1 or not kern.AVAILABLE or steps is not None:
            return self._run_loop(th, w, tq, gaps, steps)
        c, s, x, P, X = self._kernel_pack()
        p, cov, coupled, valid, nis = kern.run_kernel(c[0], s[0], x[0], P[0], X[0], th, w, tq,
                                                      gaps)
        self._kernel_unpack(s, x, P, X)
        return LocalizerOutput(p=p, cov=cov, coupled=coupled, valid=valid, nis=nis)

    def _run_loop(self, th: Array, w: Array, tq: Array, gaps: Array,
                  steps: Array | None = None) -> LocalizerOutput:
        k, n = th.size, self.n
        p, cov = np.zeros((k, 3)), np.zeros((k, 3, 3))
        coupled, valid = np.zeros(k, bool), np.zeros(k, bool)
        everywhere = np.ones(n, bool)
        for j in range(k):
            if gaps[j] > 0.0:
                self.notify_gap(everywhere, float(gaps[j]))
            if steps is not None:
                self.shift_magnet(steps[j])
            o = self.update(th[j], w[j], tq[j])
            p[j], cov[j], coupled[j], valid[j] = o.p[0], o.cov[0], o.coupled[0], o.valid[0]
        return LocalizerOutput(p=p, cov=cov, coupled=coupled, valid=valid)

    def _kernel_pack(self) -> tuple[Array, Array, Array, Array, Array]:
        """The filter as the kernel's arrays, the cell axis first: c (n, C_LEN), s (n, S_LEN),
        x (n, 10), P (n, 10, 10), X (n, 9, 10) (copies; :meth:`_kernel_unpack` takes them back)."""
        from umd_localizer import ekf_kernel as K
        n = self.n
        if self._kc is None:      # the constants, once (set in __init__ only)
            k0 = np.zeros(K.C_LEN)
            k0[[K.C_H, K.C_ALPHA, K.C_SUB, K.C_BLOCK, K.C_2D]] = (
                self.h, self._alpha, self.substeps, self.block, float(self.mode == '2d'))
            k0[[K.C_RNOISE, K.C_MODEL_ERR, K.C_SIG_B0, K.C_SIG_J0]] = (
                self._r_noise, self._model_error, self._sigma_b0, self._sigma_j0)
            k0[[K.C_SIG_LS0, K.C_SIG_LC0, K.C_SIG_A0]] = (
                self._sigma_ls0, self._sigma_lc0, self._sigma_a0)
            k0[[K.C_RWHITE, K.C_RQUANT, K.C_TBLOCK, K.C_CARRIER, K.C_PAT, K.C_G]] = (
                self._r_white, self._r_quant, self._t_block, float(self._carrier), self._pat,
                self._g)
            mon = self.monitor
            k0[[K.C_ACC_BETA, K.C_SIG_ACC, K.C_COH_BB, K.C_COH_LO, K.C_COH_HI, K.C_MEAN_BB,
                K.C_COH_HOLD]] = (self._acc_beta, self._sigma_acc, mon.blk_beta, mon.low,
                                  mon.high, mon.mean_blk_beta, mon.HOLDOFF)
            k0[[K.C_ACC_GATE, K.C_OMEGA_MIN, K.C_TUBE, K.C_MAX_STEP, K.C_HOLDOFF, K.C_STEPOUT,
                K.C_NIS_BETA, K.C_BIAS_DIR, K.C_OVER]] = (
                self._accel_gate, self._omega_min, self._tube, self._max_step, self._holdoff,
                float(mon.enabled), self._nis_beta, float(self._bias_dir), self._overspeed)
            k0[[K.C_CPS, K.C_LOCKW, K.C_UNLOCKED, K.C_LOCKMEM, K.C_LOCKMIN]] = (
                self._cps, self._lock_w, self._unlocked, self._lock_mem, self._lock_min)
            k0[K.C_QC:K.C_QC + _D] = self._Qc
            self._kc = k0
        c = self._kc_rep          # the constants per cell (the kernel only reads c)
        if c is None or c.shape[0] != n:
            c = self._kc_rep = np.repeat(self._kc[None, :], n, axis=0)
        mon = self.monitor
        idx, arrays = self._kernel_scalars()
        # the per-cell values (select() may have changed them) and the magnet's position
        cells = (self._kappa0, self._Mm, self._gap, self._a0, self._py0, self._sigma_p0,
                 self._sigma_gap0, self.magnet[:, 1])
        started = self._th_prev is not None
        if n == 1:                # the live filter: scalars, ~5x cheaper than (1,) slices
            row = c[0]
            for i, v in zip(K.C_PER_CELL, cells):
                row[i] = v if isinstance(v, float) else v[0]
            s = np.zeros((1, K.S_LEN))
            r = s[0]
            for i, v in zip(idx, arrays):
                r[i] = v[0]
            for i, z in ((K.S_C2R, mon.c2), (K.S_DSR, mon.dsum), (K.S_ESR, mon.esum)):
                z0 = complex(z[0])
                r[i], r[i + 1] = z0.real, z0.imag
            if started:
                r[K.S_TH_PREV] = self._th_prev[0]
            r[K.S_RESYNC] = float(self._resync[0]) if hasattr(self, '_resync') else 0.0
        else:
            c[:, K.C_PER_CELL] = np.array([_per_cell(v, n) for v in cells]).T
            s = np.zeros((n, K.S_LEN))
            if started:
                s[:, K.S_TH_PREV] = self._th_prev
            for i, z in ((K.S_C2R, mon.c2), (K.S_DSR, mon.dsum), (K.S_ESR, mon.esum)):
                s[:, i], s[:, i + 1] = z.real, z.imag
            s[:, idx] = np.array(arrays, dtype=float).T
            s[:, K.S_RESYNC] = getattr(self, '_resync', np.zeros(n, bool))
        s[:, K.S_STARTED] = float(started)
        s[:, K.S_COUNT] = self._count
        X = self._X.copy() if hasattr(self, '_X') else np.zeros((n, len(_PERT) + 1, _D))
        return c, s, self.x.copy(), self.P.copy(), X

    def _kernel_scalars(self) -> tuple[list[int], list[Array]]:
        """The scalar state's indices in the kernel's ``s`` and the per-cell arrays they mirror
        (in that order)."""
        from umd_localizer import ekf_kernel as K
        mon = self.monitor
        return K.S_MIRRORED, [
            self._w_lp, self._since_gate, mon.tmean, mon.tvar, mon.n_blocks, mon.coherence,
            self._wabs, self._t_out, self._wsum, self._wprev, self._gate, self._zsum,
            self._zcnt, self._zlast, self._have_y, self.coupled, self.amp, self.nis, self.y,
            self.S, self.updated, self._over, self._w_lock]

    def _kernel_unpack(self, s: Array, x: Array, P: Array, X: Array) -> None:
        from umd_localizer import ekf_kernel as K
        if s[0, K.S_STARTED] < 0.5:
            return
        self._th_prev = s[:, K.S_TH_PREV].copy()
        mon = self.monitor
        if self.n == 1:
            r = s[0].tolist()
            for name, i in (('c2', K.S_C2R), ('dsum', K.S_DSR), ('esum', K.S_ESR)):
                setattr(mon, name, np.array([complex(r[i], r[i + 1])]))
        else:
            mon.c2 = s[:, K.S_C2R] + 1j * s[:, K.S_C2I]
            mon.dsum = s[:, K.S_DSR] + 1j * s[:, K.S_DSI]
            mon.esum = s[:, K.S_ESR] + 1j * s[:, K.S_ESI]
        idx, arrays = self._kernel_scalars()
        rows = s[:, idx].T                 # the kernel stores flags as 0.0 / 1.0
        if self.n == 1:                    # (item assignment: ~10x cheaper than a slice's)
            for v, value in zip(arrays, rows[:, 0].tolist()):
                v[0] = value
        else:
            for v, row in zip(arrays, rows):
                v[:] = row
        self._count = int(s[0, K.S_COUNT])
        self._resync = s[:, K.S_RESYNC] > 0.5
        self.x, self.P, self._X = x, P, X

    def _output(self) -> LocalizerOutput:
        n = self.n
        p = np.zeros((n, 3))
        x = self._X[:, 0, :]   # the mean propagated to this sample, not the block start
        p[:, 1] = x[:, IDX['py']]
        p[:, 2] = x[:, IDX['pz']]
        cov = np.zeros((n, 3, 3))
        cov[:, 1:, 1:] = self.P[:, :2, :2]
        cov[:, 0, 0] = 1e-12
        if self.mode == '1d':
            cov[:, 2, 2] = 1e-12
        valid = np.isfinite(p).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
        return LocalizerOutput(p=p, cov=cov, coupled=self.coupled.copy(), valid=valid)
