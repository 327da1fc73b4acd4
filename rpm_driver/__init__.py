"""rpm_driver: tooling for putting a real motor driver in the simulator's place.

``rpm_driver_adapter`` (:mod:`rpm_driver.adapter`) converts a vendor driver's units and topics to
the contract; ``umd_driver_check`` (:mod:`rpm_driver.check`) checks a driver against it, with the
pure rules in :mod:`rpm_driver.conformance` and the unit conversions in :mod:`rpm_driver.units`.
"""
from __future__ import annotations

__all__ = ['adapter', 'check', 'conformance', 'units']
