"""
Mission geometry: virtual leader path, formation slots, clear points, limits (SPEC §2.2, §9).

Everything is built from plain Python values so that a YAML scenario loader can construct it.
"""

import bisect
from dataclasses import dataclass, field
import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

TOPOLOGIES = ('chain', 'star')


@dataclass(frozen=True)
class PathLeg:
    """
    One leg of the virtual leader's path: constant velocity for a duration (zero velocity = hold).

    Attributes
    ----------
    duration_s : float
        Length of the leg [s], > 0.
    velocity_mps : tuple[float, float]
        Velocity (vx, vy) in ``world`` [m/s].

    """

    duration_s: float
    velocity_mps: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f'duration_s must be > 0; got {self.duration_s}')
        velocity = tuple(float(v) for v in self.velocity_mps)
        if len(velocity) != 2 or not all(math.isfinite(v) for v in velocity):
            raise ValueError(f'velocity_mps must be two finite numbers; got {self.velocity_mps}')
        object.__setattr__(self, 'velocity_mps', velocity)


@dataclass(frozen=True)
class FormationPath:
    """
    Virtual leader path p_v(t): constant-velocity legs from ``start_m``, then a hold.

    Attributes
    ----------
    start_m : tuple[float, float]
        p_v(0) [m] (UAV1's initial slot).
    legs : tuple[PathLeg, ...]
        The legs in order; a leading zero-velocity leg is the hover phase.

    """

    start_m: tuple[float, float]
    legs: tuple[PathLeg, ...] = ()

    def __post_init__(self) -> None:
        start = tuple(float(v) for v in self.start_m)
        if len(start) != 2 or not all(math.isfinite(v) for v in start):
            raise ValueError(f'start_m must be two finite numbers; got {self.start_m}')
        legs = tuple(self.legs)
        for leg in legs:
            if not isinstance(leg, PathLeg):
                raise TypeError(f'legs must be PathLeg; got {type(leg).__name__}')
        object.__setattr__(self, 'start_m', start)
        object.__setattr__(self, 'legs', legs)
        n = len(legs)
        t0 = np.zeros(n + 1)
        p0 = np.zeros((n + 1, 2))
        v = np.zeros((n + 1, 2))
        p0[0] = start
        for i, leg in enumerate(legs):
            v[i] = leg.velocity_mps
            t0[i + 1] = t0[i] + leg.duration_s
            p0[i + 1] = p0[i] + v[i] * leg.duration_s
        # Segment i starts at t0[i] from p0[i] with velocity v[i]; the last segment holds.
        object.__setattr__(self, '_t0', t0)
        object.__setattr__(self, '_p0', p0)
        object.__setattr__(self, '_v', v)
        # Plain-float copies for the scalar fast paths (bisect instead of numpy calls).
        object.__setattr__(self, '_t0_list', [float(x) for x in t0])
        object.__setattr__(self, '_rows', [(float(t0[i]), float(p0[i, 0]), float(p0[i, 1]),
                                            float(v[i, 0]), float(v[i, 1]))
                                           for i in range(n + 1)])
        hover = 0.0
        for leg in legs:
            if leg.velocity_mps != (0.0, 0.0):
                break
            hover += leg.duration_s
        object.__setattr__(self, '_hover_s', hover)

    @property
    def hover_s(self) -> float:
        """Return the length of the initial hold (hover phase) [s]."""
        return float(self._hover_s)  # type: ignore[attr-defined]

    @property
    def end_s(self) -> float:
        """Return the end of the last leg [s]."""
        return float(self._t0[-1])  # type: ignore[attr-defined]

    def _segment(self, t_s: FloatArray | float) -> npt.NDArray[np.intp]:
        t0 = self._t0  # type: ignore[attr-defined]
        # (np.clip on integer arrays is slow: it builds dtype limits on every call.)
        i = np.searchsorted(t0, t_s, side='right') - 1
        return np.minimum(np.maximum(i, 0), len(t0) - 1)

    def position(self, t_s: FloatArray | float) -> FloatArray:
        """
        Return p_v(t) [m], shape (..., 2) for t of shape (...); t < 0 gives the start.

        Parameters
        ----------
        t_s : ndarray | float
            Mission time(s) [s].

        Returns
        -------
        ndarray
            Position(s).

        """
        t = np.maximum(np.asarray(t_s, dtype=float), 0.0)
        i = self._segment(t)
        return self._p0[i] + self._v[i] * (t - self._t0[i])[..., None]  # type: ignore

    def velocity(self, t_s: FloatArray | float) -> FloatArray:
        """
        Return dp_v/dt(t) [m/s], shape (..., 2); zero before 0 and after the last leg.

        Parameters
        ----------
        t_s : ndarray | float
            Mission time(s) [s].

        Returns
        -------
        ndarray
            Velocity(ies).

        """
        t = np.asarray(t_s, dtype=float)
        i = self._segment(np.maximum(t, 0.0))
        v = self._v[i].copy()  # type: ignore[attr-defined]
        v[t < 0.0] = 0.0
        return v

    def position_velocity_into(self, times_s: FloatArray, out: FloatArray) -> None:
        """
        Write [p_v, v_v] rows for each time into ``out`` (len(times), 4).

        Parameters
        ----------
        times_s : ndarray
            (M,) times [s], non-negative.
        out : ndarray
            (M, 4) buffer: columns x, y, vx, vy.

        """
        t_list = self._t0_list  # type: ignore[attr-defined]
        first = max(bisect.bisect_right(t_list, float(times_s[0])) - 1, 0)
        last = max(bisect.bisect_right(t_list, float(times_s[-1])) - 1, 0)
        if first == last:  # one leg over the whole horizon: no per-row indexing
            t0, px, py, vx, vy = self._rows[first]  # type: ignore[attr-defined]
            out[:, 2] = vx
            out[:, 3] = vy
            np.multiply(times_s - t0, vx, out=out[:, 0])
            np.multiply(times_s - t0, vy, out=out[:, 1])
            out[:, 0] += px
            out[:, 1] += py
            return
        i = self._segment(times_s)
        v = self._v[i]  # type: ignore[attr-defined]
        out[:, 2:] = v
        out[:, :2] = self._p0[i] + v * (times_s - self._t0[i])[:, None]  # type: ignore

    def state(self, t_s: float) -> tuple[float, float, float, float]:
        """
        Return (x, y, vx, vy) of the virtual leader at ``t_s`` as floats (scalar fast path).

        Parameters
        ----------
        t_s : float
            Mission time [s]; t < 0 gives the start at rest.

        Returns
        -------
        tuple of float
            Position [m] and velocity [m/s].

        """
        if t_s < 0.0:
            return self.start_m[0], self.start_m[1], 0.0, 0.0
        t_list = self._t0_list  # type: ignore[attr-defined]
        i = max(bisect.bisect_right(t_list, t_s) - 1, 0)
        t0, px, py, vx, vy = self._rows[i]  # type: ignore[attr-defined]
        dt = t_s - t0
        return px + vx * dt, py + vy * dt, vx, vy


@dataclass(frozen=True)
class MissionGeometry:
    """
    Geometry and limits of one mission, shared by every UAV's controller.

    Attributes
    ----------
    path : FormationPath
        The virtual leader's path.
    slots_m : dict[int, tuple[float, float]]
        Slot offset o_i of each UAV relative to the virtual leader [m].
    topology : str
        'chain' (reference = predecessor in the ascending-id chain of FORMATION UAVs) or 'star'
        (reference = chain head).
    clear_points_m : dict[int, tuple[float, float]]
        Absolute points [m] that replace the slots of FORMATION UAVs after the first switch (hold
        there).
    altitude_m : float
        Flight altitude set-point [m].
    setpoint_box : tuple
        ((xmin, xmax), (ymin, ymax), (zmin, zmax)) [m]: every set-point stays inside.
    max_speed_mps : float
        Maximum ground speed [m/s].

    """

    path: FormationPath
    slots_m: dict[int, tuple[float, float]]
    topology: str = 'chain'
    clear_points_m: dict[int, tuple[float, float]] = field(default_factory=dict)
    altitude_m: float = 1.0
    setpoint_box: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (-100.0, 100.0), (-100.0, 100.0), (0.0, 3.0))
    max_speed_mps: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.path, FormationPath):
            raise TypeError(f'path must be a FormationPath; got {type(self.path).__name__}')
        if self.topology not in TOPOLOGIES:
            raise ValueError(f'topology must be one of {TOPOLOGIES}; got {self.topology!r}')
        slots = {int(k): _pair(v, f'slots_m[{k}]') for k, v in dict(self.slots_m).items()}
        if not slots:
            raise ValueError('slots_m must not be empty')
        clear = {int(k): _pair(v, f'clear_points_m[{k}]')
                 for k, v in dict(self.clear_points_m).items()}
        box = tuple(_pair(b, 'setpoint_box') for b in self.setpoint_box)
        if len(box) != 3 or any(lo >= hi for lo, hi in box):
            raise ValueError(f'setpoint_box must be three (min, max) pairs with min < max; '
                             f'got {self.setpoint_box}')
        if not (math.isfinite(self.altitude_m) and box[2][0] <= self.altitude_m <= box[2][1]):
            raise ValueError(f'altitude_m must be inside the setpoint box z range; got '
                             f'{self.altitude_m}')
        if not (math.isfinite(self.max_speed_mps) and self.max_speed_mps > 0.0):
            raise ValueError(f'max_speed_mps must be > 0; got {self.max_speed_mps}')
        object.__setattr__(self, 'slots_m', slots)
        object.__setattr__(self, 'clear_points_m', clear)
        object.__setattr__(self, 'setpoint_box', box)
        object.__setattr__(self, 'altitude_m', float(self.altitude_m))
        object.__setattr__(self, 'max_speed_mps', float(self.max_speed_mps))

    def slot(self, uav_id: int) -> tuple[float, float]:
        """Return UAV ``uav_id``'s slot offset [m] (ValueError if it has none)."""
        try:
            return self.slots_m[uav_id]
        except KeyError:
            raise ValueError(f'UAV {uav_id} has no slot in the mission') from None

    def slot_position(self, uav_id: int, t_s: float) -> FloatArray:
        """Return the absolute slot position p_v(t) + o_i [m], shape (2,)."""
        x, y, _, _ = self.path.state(t_s)
        ox, oy = self.slot(uav_id)
        return np.array([x + ox, y + oy])


def _pair(value: object, name: str) -> tuple[float, float]:
    try:
        pair = tuple(float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be two numbers; got {value!r}') from None
    if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
        raise ValueError(f'{name} must be two finite numbers; got {value!r}')
    return pair  # type: ignore[return-value]
