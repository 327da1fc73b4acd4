"""The nodes read the calibration's parameter file (the rcl YAML parser, the array parameter).

In-process nodes on a private rclpy Context; run inside a private network namespace like the
other graph tests (``make test``).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from msg_defs.params import PhysicalParams
from rpm_calib.core import Calibration
from rpm_calib.report import params_yaml


def _calibration() -> Calibration:
    return Calibration(rotor_inertia=2.6e-5, viscous_friction=1.9e-6, coulomb_friction=2.0e-3,
                       coulomb_friction_asymmetry=2.0e-4,
                       cogging_harmonics=(1e-4, -5e-5, 3e-4, 8e-4),
                       sigma={'rotor_inertia': 1e-7, 'viscous_friction': 1e-7,
                              'coulomb_friction': 1e-6, 'coulomb_friction_asymmetry': 1e-6,
                              'cogging_harmonics': (1e-6,) * 4},
                       residual_rms=5e-5, speeds=(-3.0, 3.0), roller_deviation=0.0,
                       roller_deviation_sigma=0.0, n_windows=100, n_samples=1000,
                       torque_ripple_harmonics=(0.0, 0.0, 5e-3, -1e-3),
                       speed_residual_table=(6.25, 1e-6, -2e-6, -6.25, 0.0, 3e-6))


@pytest.mark.graph
def test_observer_and_simulator_read_the_calibration_file(tmp_path: Path) -> None:
    import rclpy
    from rclpy.parameter import Parameter

    from rpm_observer.node import ObserverNode
    from rpm_sim.node import SimNode

    path = tmp_path / 'rig.yaml'
    path.write_text(params_yaml(_calibration(), PhysicalParams()))
    ctx = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=ctx)
    nodes = []
    try:
        obs = ObserverNode(context=ctx)
        nodes.append(obs)
        assert obs.stream.cfg.cogging_harmonics == (1e-4, -5e-5, 3e-4, 8e-4)
        assert obs.stream.cfg.coulomb_friction == 2.0e-3
        assert obs.stream.cfg.coulomb_friction_asymmetry == 2.0e-4
        assert obs.stream.cfg.rotor_inertia == 2.6e-5
        assert obs.stream.cfg.torque_ripple_harmonics == (0.0, 0.0, 5e-3, -1e-3)
        assert obs.stream.cfg.speed_residual_table == (6.25, 1e-6, -2e-6, -6.25, 0.0, 3e-6)
        # overlapping speeds are refused with the reason, the table stays
        res = obs.set_parameters([Parameter('speed_residual_table',
                                            value=[6.25, 0.0, 0.0, 6.3, 0.0, 0.0])])
        assert not res[0].successful and 'overlap' in res[0].reason
        assert obs.stream.cfg.speed_residual_table == (6.25, 1e-6, -2e-6, -6.25, 0.0, 3e-6)
        res = obs.set_parameters([Parameter('torque_ripple_harmonics', value=[0.0, 0.9])])
        assert not res[0].successful and 'torque_ripple_harmonics' in res[0].reason
        assert obs.stream.cfg.torque_ripple_harmonics == (0.0, 0.0, 5e-3, -1e-3)
        # an odd-length array is refused with a reason, the old value stays
        res = obs.set_parameters([Parameter('cogging_harmonics', value=[1e-4, 2e-4, 3e-4])])
        assert not res[0].successful and 'multiple of 2' in res[0].reason
        assert obs.stream.cfg.cogging_harmonics == (1e-4, -5e-5, 3e-4, 8e-4)
        res = obs.set_parameters([Parameter('cogging_harmonics', value=[0.0, 1e-4])])
        assert res[0].successful and obs.stream.cfg.cogging_harmonics == (0.0, 1e-4)
        # the simulator declares its array options and ignores the belief's friction
        sim = SimNode(context=ctx)
        nodes.append(sim)
        opts = sim.drv.options
        assert opts.sim_cogging_harmonics == () and opts.sim_coulomb_friction == 0
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.graph
def test_observer_without_the_new_parameters_is_unchanged() -> None:
    import rclpy

    from rpm_observer.node import ObserverNode

    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    try:
        obs = ObserverNode(context=ctx)
        assert not obs.stream.cfg.compensates and obs.stream.cfg.cogging_harmonics == ()
        obs.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.graph
def test_live_calibration_of_the_simulator_node(procs: object, tmp_path: Path) -> None:
    """umd_calibrate live against rpm_sim (roller removed, 2 mN*m Coulomb friction, cogging):
    it drives the motion through rpm/velocity_command and identifies the friction; a short
    motion (about 10 s), so the tolerances are wide; rates are not asserted."""
    import subprocess
    import sys

    from msg_defs.params import load_params_file

    sim_yaml = tmp_path / 'sim.yaml'
    sim_yaml.write_text('/**:\n  ros__parameters:\n    umd_moment: 1.0e-9\n'
                        '    sim_coulomb_friction: 2.0e-3\n'
                        '    sim_cogging_harmonics: [0.0, 0.0, 3.0e-4, 8.0e-4]\n')
    start = procs.start  # type: ignore[attr-defined]
    start('rpm_sim', '--ros-args', '--params-file', str(sim_yaml))
    out = tmp_path / 'rig.yaml'
    exe = str(Path(sys.executable).parent / 'umd_calibrate')
    p = subprocess.run([exe, '--out', str(out), '--speeds', '1,2,4', '--hold', '0.8',
                        '--slow-turns', '1', '--harmonics', '4', '--min-speeds', '2',
                        '--wait', '20'], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    prm = PhysicalParams.from_mapping(load_params_file(out))
    assert prm.coulomb_friction == pytest.approx(2.0e-3, rel=0.1)
    assert prm.cogging_harmonics[3] == pytest.approx(8.0e-4, abs=1.5e-4)
