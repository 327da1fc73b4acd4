"""Exception types shared by every package of umd_rpm."""
from __future__ import annotations

__all__ = ['UmdError', 'ParameterError', 'InputRejected', 'BagError', 'CalibrationRefused']


class UmdError(Exception):
    """Base class of every error this project raises on purpose."""


class ParameterError(UmdError, ValueError):
    """A parameter value is outside its documented range."""


class InputRejected(UmdError, ValueError):
    """A message failed validation; the text says why."""


class BagError(UmdError):
    """A bag cannot be read or written as asked."""


class CalibrationRefused(UmdError, ValueError):
    """The data cannot identify a parameter the calibration was asked for; the text says why."""
