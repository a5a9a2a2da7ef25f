"""Angles: the one wrap onto [-pi, pi) every module uses (headings, errors, courses)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

TWO_PI = 2.0 * math.pi


def wrap(angle_rad: float) -> float:
    """Map an angle to [-pi, pi)."""
    wrapped = (angle_rad + math.pi) % TWO_PI - math.pi
    # Just below -pi the modulo rounds up to exactly 2 pi, which would give +pi.
    return wrapped - TWO_PI if wrapped >= math.pi else wrapped


def wrap_array(angle_rad: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """`wrap` over an array: a heading error across the seam is the short way round."""
    a = np.asarray(angle_rad, dtype=np.float64)
    wrapped = np.mod(a + math.pi, TWO_PI) - math.pi
    return np.where(wrapped >= math.pi, wrapped - TWO_PI, wrapped)
