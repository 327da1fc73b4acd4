"""Pure tests of rpm_driver.units: driver unit conventions <-> the contract's SI units."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from msg_defs.errors import ParameterError
from rpm_driver.units import (DriverUnits, angle_scale, effort_scale, parse_effort_kind,
                            parse_velocity_unit, velocity_scale)

pytestmark = pytest.mark.unit


def test_scales_against_definitions() -> None:
    assert angle_scale('rad') == 1.0
    assert angle_scale('turns') == pytest.approx(2 * math.pi)
    assert velocity_scale('rad/s') == 1.0
    assert velocity_scale('turns/s') == pytest.approx(2 * math.pi)
    # 60 rpm is one turn per second
    assert 60.0 * velocity_scale('rpm') == pytest.approx(2 * math.pi)
    assert effort_scale('torque', torque_constant=0.03) == 1.0
    assert effort_scale('current_A', torque_constant=0.03) == pytest.approx(0.03)
    assert effort_scale('current_mA', torque_constant=0.03) == pytest.approx(3e-5)


def test_aliases_are_canonicalised() -> None:
    assert parse_velocity_unit('RPM') == 'rpm'
    assert parse_velocity_unit('rev/s') == 'turns/s'
    assert parse_effort_kind('mA') == 'current_mA'
    assert parse_effort_kind('A') == 'current_A'
    assert DriverUnits(angle_unit='turn').angle_unit == 'turns'


def test_odrive_like_sample_to_contract() -> None:
    # ODrive: 0.5 turns, 2 turns/s, 1.5 A with K_t = 0.04 N*m/A
    u = DriverUnits(angle_unit='turns', velocity_unit='turns/s', effort_kind='current_A',
                    torque_constant=0.04)
    th, w, tau = u.to_contract(position=0.5, velocity=2.0, effort=1.5)
    assert_allclose([th, w, tau], [math.pi, 4 * math.pi, 0.06])


def test_dynamixel_like_sample_to_contract() -> None:
    u = DriverUnits(angle_unit='rad', velocity_unit='rpm', effort_kind='current_mA',
                    torque_constant=30.2e-3)
    th, w, tau = u.to_contract(position=1.0, velocity=30.0, effort=100.0)
    assert_allclose([th, w, tau], [1.0, math.pi, 30.2e-3 * 0.1])


@pytest.mark.parametrize('angle', ['rad', 'turns', 'deg'])
@pytest.mark.parametrize('vel', ['rad/s', 'turns/s', 'rpm', 'deg/s'])
@pytest.mark.parametrize('eff', ['torque', 'current_A', 'current_mA'])
def test_round_trip(angle: str, vel: str, eff: str) -> None:
    u = DriverUnits(angle_unit=angle, velocity_unit=vel, effort_kind=eff, torque_constant=0.05)
    rng = np.random.default_rng(1)
    for th, w, tau in rng.normal(size=(20, 3)) * [10.0, 30.0, 0.01]:
        raw = u.from_contract(theta=th, omega=w, effort=tau)
        assert_allclose(u.to_contract(position=raw[0], velocity=raw[1], effort=raw[2]),
                        [th, w, tau], rtol=1e-12)
        assert u.command_from_driver(u.command_to_driver(w)) == pytest.approx(w, rel=1e-12)


def test_command_in_driver_units() -> None:
    assert DriverUnits(velocity_unit='turns/s').command_to_driver(2 * math.pi) == \
        pytest.approx(1.0)
    assert DriverUnits(velocity_unit='rpm').command_to_driver(2 * math.pi) == pytest.approx(60.0)
    assert DriverUnits().command_to_driver(3.0) == 3.0


def test_non_finite_passes_through_for_the_validator() -> None:
    th, w, tau = DriverUnits(angle_unit='turns').to_contract(position=math.nan, velocity=math.inf,
                                                             effort=1.0)
    assert math.isnan(th) and math.isinf(w)


@pytest.mark.parametrize('kwargs, name', [
    ({'angle_unit': 'gradians'}, 'angle_unit'),
    ({'velocity_unit': 'm/s'}, 'velocity_unit'),
    ({'effort_kind': 'voltage'}, 'effort_kind'),
    ({'effort_kind': 3}, 'effort_kind'),
    ({'torque_constant': 0.0}, 'torque_constant'),
    ({'torque_constant': -1.0}, 'torque_constant'),
    ({'torque_constant': math.nan}, 'torque_constant'),
    ({'torque_constant': 'big'}, 'torque_constant'),
])
def test_invalid_conventions_are_refused_by_name(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        DriverUnits(**kwargs)  # type: ignore[arg-type]


def test_a_choice_given_as_a_yaml_boolean() -> None:
    """ROS parses parameters as YAML 1.1: ``-p stage:=y`` arrives as true. A string parameter
    with choices takes the one choice that YAML word spells, and refuses anything else with a
    message that says why."""
    from msg_defs.errors import ParameterError
    from msg_defs.params import ParamSpec
    stage = ParamSpec('stage', 'none', '', 'carrier', choices=('none', 'y', 'yz', 'external'))
    assert stage.check(True) == 'y' and stage.check('yz') == 'yz'
    with pytest.raises(ParameterError, match='unquoted y, n'):
        stage.check(False)
    onoff = ParamSpec('mode', 'off', '', 'm', choices=('on', 'off', 'auto'))
    assert (onoff.check(True), onoff.check(False)) == ('on', 'off')
    with pytest.raises(ParameterError, match="must be one of"):
        ParamSpec('controller', 'safe', '', 'c', choices=('safe', 'pid')).check(True)
