"""The field of a finite magnet, as a correction to the dipole's (pure numpy at run time).

The rotating magnet of a real rig is a cylinder, diametrically magnetised, turning about its own
axis (x). Near it, its field is not the dipole's: for the elongated ⌀25 x 45 mm NdFeB magnet of
the default table it differs by about 2 % at 100 mm. In the plane of the roller (x = 0) the
field at distance rho, in the frame of the direction of r (radial, tangential), depends only on
rho and on a = theta - alpha, the angle of the moment M from r (rotational symmetry about x).
Normalised by mu0/4pi |M| / rho^3, the dipole's is g = (2 cos a, -sin a); the cylinder's is

    g_r = 2 cos a + sum_k c_k(rho) cos(k a),   g_t = -sin a + sum_k s_k(rho) sin(k a),

k odd (the magnet's mirror symmetries leave no other terms). The coefficients are computed once
with magpylib (``python -m umd_physics.finite_magnet --write``: the exact field of a uniformly
magnetised cylinder, not a multipole fit) and stored in ``data/``; at run time they are
interpolated in log rho. With the roller's moment at b = psi - alpha and K = mu0/4pi |M||m| /
rho^3, the corrections to the dipole couplings of :func:`umd_physics.dipole.coupling_x` follow
from U = -m . B_M:

* dT_umd = (m x dB)_x        = K (cos b dg_t - sin b dg_r)
* dT_rpm = -dU/d theta       = K (cos b d(dg_r)/da + sin b d(dg_t)/da)
* d(m . B)                    = K (cos b dg_r + sin b dg_t)

``test_finite_magnet`` checks the stored table against magpylib at points off the grid, the
energy form against :func:`coupling_x` for the dipole, and the deviation figures above.
"""
from __future__ import annotations

import argparse
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ['CylinderTable', 'cylinder_table', 'compute_table', 'DEFAULT_CYLINDER']

Array = NDArray[np.float64]
#: (diameter, length) in m of the stored table
DEFAULT_CYLINDER = (0.025, 0.045)
_ORDERS = (1, 3, 5, 7, 9)
_DATA = Path(__file__).with_name('data')


def _name(diameter: float, length: float) -> Path:
    return _DATA / f'cylinder_d{diameter * 1e3:.0f}_l{length * 1e3:.0f}.npz'


class CylinderTable:
    """The correction coefficients c_k(rho), s_k(rho) of one cylinder, and their use."""

    def __init__(self, rho: Array, c: Array, s: Array, orders: Array) -> None:
        self.log_rho = np.log(np.asarray(rho, dtype=float))
        self.c = np.asarray(c, dtype=float)             # (K, n_rho)
        self.s = np.asarray(s, dtype=float)
        self.k = np.asarray(orders, dtype=float)

    def coefficients(self, rho: Any) -> tuple[Array, Array]:
        """c_k and s_k at rho (m), shape (K, ...); beyond the table: the last value scaled
        as rho^-2 (the leading correction of a finite magnet's field relative to the dipole)."""
        lr = np.log(np.asarray(rho, dtype=float))
        lo, hi = self.log_rho[0], self.log_rho[-1]
        x = np.clip(lr, lo, hi)
        c = np.stack([np.interp(x, self.log_rho, ck) for ck in self.c])
        s = np.stack([np.interp(x, self.log_rho, sk) for sk in self.s])
        far = np.exp(-2.0 * np.maximum(lr - hi, 0.0))
        return c * far, s * far

    def correction(self, rho: Any, a: Any, b: Any) -> tuple[Array, Array, Array]:
        """(dT_umd, dT_rpm, d(m.B)) per K = mu0/4pi |M||m| / rho^3, at distance rho (m), with
        a = theta - alpha and b = psi - alpha (rad)."""
        c, s = self.coefficients(rho)
        ka = self.k.reshape((-1,) + (1,) * np.ndim(a)) * np.asarray(a)[None]
        kk = self.k.reshape((-1,) + (1,) * np.ndim(a))
        cos_ka, sin_ka = np.cos(ka), np.sin(ka)
        dgr = (c * cos_ka).sum(axis=0)
        dgt = (s * sin_ka).sum(axis=0)
        ddgr = (-c * kk * sin_ka).sum(axis=0)
        ddgt = (s * kk * cos_ka).sum(axis=0)
        cb, sb = np.cos(b), np.sin(b)
        return cb * dgt - sb * dgr, cb * ddgr + sb * ddgt, cb * dgr + sb * dgt

    def deviation(self, rho: float) -> float:
        """Largest |B - B_dipole| / |B_dipole| over the angle at distance rho (m)."""
        a = np.linspace(0.0, 2.0 * math.pi, 721)
        c, s = self.coefficients(rho)
        gr = 2 * np.cos(a) + (c[:, None] * np.cos(self.k[:, None] * a)).sum(axis=0)
        gt = -np.sin(a) + (s[:, None] * np.sin(self.k[:, None] * a)).sum(axis=0)
        d = np.hypot(gr - 2 * np.cos(a), gt + np.sin(a)) / np.hypot(2 * np.cos(a), np.sin(a))
        return float(d.max())


def compute_table(diameter: float, length: float, *, rho: Array | None = None,
                  n_angle: int = 128) -> tuple[Array, Array, Array, Array]:
    """(rho, c, s, orders) from magpylib's exact field of a uniformly, diametrically magnetised
    cylinder of unit moment (axis x, our rotation axis: magpylib's z)."""
    import magpylib as magpy
    if rho is None:
        rho = np.geomspace(max(0.6 * diameter, 0.02), 0.6, 90)
    vol = math.pi * (diameter / 2.0) ** 2 * length
    mu0 = 4e-7 * math.pi
    mag = magpy.magnet.Cylinder(polarization=(mu0 / vol, 0.0, 0.0),   # |M| = 1 A m^2 along x'
                                dimension=(diameter, length))
    alpha = 2.0 * math.pi * np.arange(n_angle) / n_angle       # position angle from M
    pts = np.stack([np.outer(rho, np.cos(alpha)), np.outer(rho, np.sin(alpha)),
                    np.zeros((rho.size, n_angle))], axis=-1).reshape(-1, 3)
    B = np.asarray(mag.getB(pts)).reshape(rho.size, n_angle, 3)
    er = np.stack([np.cos(alpha), np.sin(alpha)], axis=-1)        # radial unit vector
    et = np.stack([-np.sin(alpha), np.cos(alpha)], axis=-1)
    br = (B[..., :2] * er[None]).sum(-1)
    bt = (B[..., :2] * et[None]).sum(-1)
    norm = rho[:, None] ** 3 / 1e-7                               # / (mu0/4pi |M| / rho^3)
    a = -alpha                                                     # theta = 0: a = -alpha
    gr, gt = br * norm - 2 * np.cos(a), bt * norm + np.sin(a)
    orders = np.array(_ORDERS, dtype=float)
    c = np.stack([2.0 / n_angle * (gr * np.cos(k * a)).sum(axis=1) for k in orders])
    s = np.stack([2.0 / n_angle * (gt * np.sin(k * a)).sum(axis=1) for k in orders])
    return rho, c, s, orders


@lru_cache(maxsize=8)
def cylinder_table(diameter: float = DEFAULT_CYLINDER[0],
                   length: float = DEFAULT_CYLINDER[1]) -> CylinderTable:
    """The table of a cylinder: the stored one, or computed with magpylib if installed."""
    path = _name(diameter, length)
    if path.exists():
        d = np.load(path)
        return CylinderTable(d['rho'], d['c'], d['s'], d['orders'])
    try:
        return CylinderTable(*compute_table(diameter, length))
    except ImportError as exc:
        from msg_defs.errors import ParameterError
        msg = (f'no stored field table for a {diameter * 1e3:g} x {length * 1e3:g} mm magnet '
               f'({path.name}) and magpylib is not installed to compute it')
        raise ParameterError(msg) from exc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='write the stored finite-magnet field table')
    ap.add_argument('--write', action='store_true')
    ap.add_argument('--diameter', type=float, default=DEFAULT_CYLINDER[0])
    ap.add_argument('--length', type=float, default=DEFAULT_CYLINDER[1])
    args = ap.parse_args(argv)
    rho, c, s, orders = compute_table(args.diameter, args.length)
    t = CylinderTable(rho, c, s, orders)
    for r in (0.1, 0.15, 0.2):
        print(f'rho {r * 1e3:.0f} mm: max |B - B_dip| / |B_dip| = {100 * t.deviation(r):.2f} %')
    if args.write:
        _DATA.mkdir(exist_ok=True)
        np.savez(_name(args.diameter, args.length), rho=rho, c=c, s=s, orders=orders)
        print('wrote', _name(args.diameter, args.length))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
