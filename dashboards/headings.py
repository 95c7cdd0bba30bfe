"""Headings for display, shared by the live dashboard and the report figures.

No imports beyond the standard library, so either side takes it without the
other's plotting library (Rerun, matplotlib).  Inside: radians; out: degrees.
"""
from __future__ import annotations

import math

RAD2DEG = 180.0 / math.pi


def near_deg(a_rad, ref_deg=None):
    """The heading ``a_rad`` in degrees, on the turn nearest ``ref_deg`` (degrees,
    unwrapped), so that a plot runs on through north, or through +-180 deg, instead
    of jumping 360 deg; 0 <= h < 360 when there is no reference (None).

    Elementwise on numpy arrays as on floats: a set-point series against the truth
    heading at each set-point's time."""
    a = a_rad * RAD2DEG
    if ref_deg is None:
        return a % 360.0
    return ref_deg + ((a - ref_deg + 180.0) % 360.0 - 180.0)
