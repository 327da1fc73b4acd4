"""``umd_experiment``: the thesis's experiments as commands, offline and deterministic.

    umd_experiment NAME --out DIR [--params-file F] [--estimator E] [--jobs N] [--seed S]
                   [--quick] [--scheduler ADDRESS] [--chunk-cells K] [--resume]
                   [experiment options]

NAME is one of :data:`EXPERIMENTS` (``umd_experiment --help`` lists them). Each run writes
``DIR/results.json`` (documented fields in ``rows``, aggregates in ``summary``) and PNG figures,
shows a progress bar on stderr and prints a table when done. No DDS is involved: the cores run
batched in-process (``--jobs`` processes), so a run is reproducible from its seed.

``--estimator`` takes registry names joined by ``+``, each with optional ``:key=value,...``
options, e.g. ``--estimator ekf:mode=2d+thesis``; all of them see the same simulation.

``--scheduler tcp://HOST:8786`` runs the chunks on a Dask distributed cluster instead of local
processes (``--jobs`` then counts chunks; default: the cluster's worker threads). Each finished
chunk is saved to ``DIR/chunks/`` at once; ``--resume`` reuses those of an interrupted run of
the same command. ``--chunk-cells K`` caps the cells per chunk, the unit a resume can skip.
The rows do not depend on the executor, the number of workers or the chunking.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Sequence

from msg_defs.errors import UmdError

__all__ = ['EXPERIMENTS', 'main', 'run_experiment']


def _modules() -> dict[str, ModuleType]:
    from umd_run.experiments import (acquisition, calibration, long_move, long_run, pid_steps,
                                     thesis_grid, torque_estimation, tuning)
    return {m.NAME: m for m in (torque_estimation, thesis_grid, tuning, pid_steps, calibration,
                                acquisition, long_run, long_move)}


#: experiment name -> module (``NAME``, ``HELP``, ``COLUMNS``, ``configure``, ``run``, ``plot``)
EXPERIMENTS: tuple[str, ...] = ('torque-estimation', 'thesis-grid', 'tuning', 'pid-steps',
                                'calibrated-localization', 'acquisition', 'long-run',
                                'long-move')

_COMMON = ('out', 'params_file', 'estimator', 'jobs', 'seed', 'quick', 'no_progress',
           'no_figures', 'experiment', 'scheduler', 'resume', 'chunk_cells')


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='umd_experiment', description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest='experiment', required=True, metavar='NAME')
    for name, mod in _modules().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.__doc__)
        p.add_argument('--out', required=True, type=Path, help='output directory')
        p.add_argument('--params-file', default=None,
                       help='ROS parameter YAML (physical parameters and SimOptions fields)')
        p.add_argument('--estimator', default=getattr(mod, 'DEFAULT_ESTIMATOR', 'thesis'),
                       help="estimator(s): NAME[:k=v,...][+NAME...] (default %(default)s)")
        p.add_argument('--jobs', type=int, default=None,
                       help='worker processes (default 1); with --scheduler, chunks (default: '
                       "the cluster's worker threads)")
        p.add_argument('--scheduler', default=None, metavar='ADDRESS',
                       help='run the chunks on this Dask distributed scheduler '
                       '(tcp://host:port) instead of local processes')
        p.add_argument('--resume', action='store_true',
                       help='reuse the finished chunks in OUT/chunks/ of an interrupted run')
        p.add_argument('--chunk-cells', type=int, default=0, metavar='K',
                       help='at most K cells per chunk (0: one chunk per job)')
        p.add_argument('--seed', type=int, default=0, help='noise seed (default 0)')
        p.add_argument('--quick', action='store_true', help='reduced grid (tests, smoke runs)')
        p.add_argument('--no-progress', action='store_true', help='no progress bar')
        p.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
        mod.configure(p)
    return ap


def run_experiment(name: str, ctx: Any) -> dict[str, Any]:
    """Run experiment ``name`` with a :class:`~umd_run.experiments.common.Context`; write
    ``results.json`` and figures into ``ctx.out``; return the JSON payload."""
    from umd_run.experiments import common
    mods = _modules()
    if name not in mods:
        from msg_defs.errors import ParameterError
        msg = f'parameter experiment = {name!r} is not one of {list(EXPERIMENTS)}'
        raise ParameterError(msg)
    mod = mods[name]
    if getattr(ctx, 'mismatch', False):    # issue 16: the mismatch's truth is a real drive
        ctx.sim_options = common.mismatch_drive(ctx.sim_options)
    ctx.out.mkdir(parents=True, exist_ok=True)
    opts = ctx.extra.get('run_options') or common.RunOptions()
    opts = common.RunOptions(out=ctx.out, resume=opts.resume, scheduler=opts.scheduler,
                             chunk_cells=opts.chunk_cells)
    if not opts.resume:
        common.ChunkStore(ctx.out / 'chunks').clear()
    t0 = time.monotonic()
    with common.run_options(opts):
        res = mod.run(ctx)
    wall = time.monotonic() - t0
    figures = [] if ctx.extra.get('no_figures') else mod.plot(res, ctx)
    payload = {k: v for k, v in res.items() if not k.startswith('_')}
    executor = ({'scheduler': opts.scheduler} if opts.scheduler else {'jobs': ctx.jobs})
    payload = {
        'experiment': name, 'estimators': [s.label for s in ctx.estimators],
        'seed': ctx.seed, 'quick': ctx.quick, 'jobs': ctx.jobs,
        'params': {k: getattr(ctx.params, k) for k in ctx.params.__dataclass_fields__
                   if k != 'extra'},
        'sim_options': {k: getattr(ctx.sim_options, k)
                        for k in ctx.sim_options.__dataclass_fields__},
        **payload, 'figures': figures, 'executor': executor,
        'timing': {'wall_s': wall, 'cpu_s': res.get('cpu_s'),
                   'sim_seconds': res.get('sim_seconds')},
    }
    common.write_results(ctx.out, payload)
    return payload


def main(argv: Sequence[str] | None = None) -> int:
    from umd_run.experiments import common
    args = _parser().parse_args(argv)
    mod = _modules()[args.experiment]
    extra = {k: v for k, v in vars(args).items() if k not in _COMMON}
    try:
        if args.chunk_cells < 0:
            from msg_defs.errors import ParameterError
            msg = f'parameter chunk_cells = {args.chunk_cells} must be >= 0'
            raise ParameterError(msg)
        jobs = args.jobs
        if jobs is None:
            jobs = 1
            if args.scheduler:
                from umd_run.experiments.cluster import cluster_threads
                jobs = cluster_threads(args.scheduler)
        opts = common.RunOptions(resume=args.resume, scheduler=args.scheduler,
                                 chunk_cells=args.chunk_cells)
        ctx = common.Context.from_file(
            args.out, args.params_file, estimators=common.parse_estimators(args.estimator),
            jobs=max(1, jobs), seed=args.seed, quick=args.quick,
            progress=not args.no_progress,
            extra=extra | {'no_figures': args.no_figures, 'run_options': opts})
        for key in ('mismatch', 'controller', 'gap', 'steps'):
            if extra.get(key) is not None:
                setattr(ctx, key, extra[key])
        payload = run_experiment(args.experiment, ctx)
    except UmdError as exc:
        print(f'umd_experiment: error: {exc}', file=sys.stderr)
        return 2
    print(common.format_table(payload['rows'], mod.COLUMNS))
    if hasattr(mod, 'summary_text'):
        print(mod.summary_text(payload))
    t = payload['timing']
    print(f"wrote {args.out / 'results.json'} and {len(payload['figures'])} figure(s); "
          f"wall {t['wall_s']:.1f} s")
    return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
