"""Smoothing at the tactic switch (SPEC §5, S-21) and the inner-loop set-point limits."""

import math

from uav_tactics_control.model import PlantModel


def blend_factor(t_s: float, switch_time_s: float, blend_time_s: float) -> float:
    """
    Return lambda(t) = clip((t - t_s) / t_sm, 0, 1) of S-21.

    Parameters
    ----------
    t_s : float
        Now [s].
    switch_time_s : float
        Switch time t_s [s].
    blend_time_s : float
        t_sm [s] (0 gives a step).

    Returns
    -------
    float
        The blend factor in [0, 1].

    """
    if blend_time_s <= 0.0:
        return 1.0 if t_s >= switch_time_s else 0.0
    value = (t_s - switch_time_s) / blend_time_s
    return 0.0 if value <= 0.0 else (1.0 if value >= 1.0 else value)


def limit_speed(model: PlantModel, x: float, y: float, vx: float, vy: float, x_d: float,
                y_d: float, max_speed_mps: float, gain_1ps: float) -> tuple[float, float]:
    """
    Limit the set-point so that the model's acceleration along the velocity obeys a speed governor.

    The along-velocity acceleration is capped at ``gain_1ps * (max_speed - |v|)`` (so it brakes
    above the limit); the perpendicular part is kept. Continuous in the state and the set-point.

    Parameters
    ----------
    model : PlantModel
        The model used to compute the acceleration a set-point produces.
    x, y, vx, vy : float
        Measured state [m, m/s].
    x_d, y_d : float
        Set-point [m].
    max_speed_mps : float
        Ground speed limit [m/s].
    gain_1ps : float
        Governor gain [1/s].

    Returns
    -------
    tuple of float
        The limited set-point [m].

    """
    speed = math.hypot(vx, vy)
    if speed < 1e-6:
        return x_d, y_d
    ax = -model.a_x * x - model.b_x * vx + model.k_x * x_d
    ay = -model.a_y * y - model.b_y * vy + model.k_y * y_d
    ex = vx / speed
    ey = vy / speed
    along = ax * ex + ay * ey
    cap = gain_1ps * (max_speed_mps - speed)
    if along <= cap:
        return x_d, y_d
    excess = along - cap
    ax -= excess * ex
    ay -= excess * ey
    return ((ax + model.a_x * x + model.b_x * vx) / model.k_x,
            (ay + model.a_y * y + model.b_y * vy) / model.k_y)


def clip(value: float, low: float, high: float) -> float:
    """Return ``value`` clipped to [low, high] (NaN becomes ``low``)."""
    if value >= high:
        return high
    if value >= low:
        return value
    return low
