# SPDX-License-Identifier: GPL-3.0-or-later
"""Checks of scalar arguments for the Python wrappers: a value of the wrong kind is refused by name
(ValueError) instead of being converted in silence (``int(2.7)`` is 2, ``bool("no")`` is True) or
reaching the binding as a raw nanobind TypeError (an integer out of C++'s range)."""

from __future__ import annotations

import numbers

import numpy as np

INT_MAX = 2**31 - 1
LONG_MAX = 2**63 - 1


def integer(value, name, lo=0, hi=INT_MAX):
    """An integer in [lo, hi] (a Python or numpy integer; not a bool, not a float)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value}")
    return int(value)


def flag(value, name):
    """True or False (a Python or numpy bool)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def real(value, name):
    """A real number as a float (not a bool, a string or a complex number; it may be inf or NaN: the
    callee checks its range and says which it wants)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except OverflowError:
        raise ValueError(f"{name} is too large for a double: {value}") from None

