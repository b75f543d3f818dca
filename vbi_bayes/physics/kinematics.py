"""Where the vehicle is: the front axle's position and speed over the time grid.

A `[scenario]` gives the front axle's travel as a constant speed (x0 + v t), a constant
acceleration from that speed (x0 + v t + a t^2 / 2), or a table of (time, position) rows,
interpolated by a monotone cubic (PCHIP: the speed it implies is continuous and the position
never runs backwards between rows). The other axles follow at their fixed offsets.
"""

from __future__ import annotations

import numpy as np
import scipy.interpolate


def front_axle_motion(scenario) -> tuple[np.ndarray, np.ndarray]:
    """Front axle position x(t_k) (m) and speed v(t_k) (m/s) on the scenario's time grid."""
    t = scenario.time
    if scenario.profile:
        table = np.asarray(scenario.profile, dtype=float)
        curve = scipy.interpolate.PchipInterpolator(table[:, 0], table[:, 1])
        return curve(t), curve.derivative()(t)
    a = scenario.acceleration
    return scenario.x0 + scenario.speed * t + 0.5 * a * t * t, scenario.speed + a * t
