"""Where the vehicle is: the front axle's position and speed over the time grid.

A `[scenario]` gives the front axle's travel as a constant speed (x0 + v t), a constant
acceleration from that speed (x0 + v t + a t^2 / 2), or a table of (time, position) rows,
interpolated by a monotone cubic (PCHIP: the speed it implies is continuous and the position
never runs backwards between rows). With ``direction = -1`` the vehicle travels towards -x
(x0 - v t ...; a table's positions then decrease). The other axles follow at their fixed
offsets behind the front axle, in the direction of travel.
"""

from __future__ import annotations

import numpy as np
import scipy.interpolate


def front_axle_motion(scenario) -> tuple[np.ndarray, np.ndarray]:
    """Front axle position x(t_k) (m) and velocity dx/dt (m/s, negative towards -x) on the
    scenario's time grid."""
    t = scenario.time
    if scenario.profile:
        table = np.asarray(scenario.profile, dtype=float)
        curve = scipy.interpolate.PchipInterpolator(table[:, 0], table[:, 1])
        return curve(t), curve.derivative()(t)
    a, sign = scenario.acceleration, scenario.direction
    travel = scenario.speed * t + 0.5 * a * t * t
    return scenario.x0 + sign * travel, sign * (scenario.speed + a * t)


def road_start(scenario) -> float:
    """Where the road's profile starts (its phases' origin and its taper from zero): the
    front axle's start, or for a pass towards -x the end of its travel, so that passes in
    both directions over one stretch roll over one road."""
    if scenario.direction > 0:
        return float(scenario.x0)
    T = scenario.duration  # the travel's end, not the last sample's
    if scenario.profile:
        table = np.asarray(scenario.profile, dtype=float)
        return float(scipy.interpolate.PchipInterpolator(table[:, 0], table[:, 1])(T))
    return float(scenario.x0 - scenario.speed * T - 0.5 * scenario.acceleration * T * T)
