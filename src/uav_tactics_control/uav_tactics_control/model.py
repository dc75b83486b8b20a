"""
Identified per-axis plant model of a Qball-X4 position loop (SPEC §1, S-1).

State of one vehicle: ``[x, y, vx, vy]`` in the ``world`` frame [m, m/s]; input: the position
set-point ``[X_d, Y_d]`` of the low-level loop [m]. Per axis ``p'' = -a p - b p' + k u``. The
altitude is a separate first-order response ``z' = (z_d - z) / altitude_tau_s``.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg
import yaml

FloatArray = npt.NDArray[np.float64]

MODEL_NAMES = ('R1', 'literal', 'R2')
_FIELDS = ('a_x', 'b_x', 'k_x', 'a_y', 'b_y', 'k_y', 'altitude_tau_s')


class ModelError(ValueError):
    """A models file that cannot be used; the message names the file and the key."""


def default_models_path() -> Path | None:
    """
    Return the repository's ``config/models.yaml`` found above this file, or None.

    Returns
    -------
    Path | None
        The first ``config/models.yaml`` in a parent directory of this module.

    """
    for parent in Path(__file__).resolve().parents:
        candidate = parent / 'config' / 'models.yaml'
        if candidate.is_file():
            return candidate
    return None


@dataclass(frozen=True)
class PlantModel:
    """
    Per-axis second-order model ``p'' = -a p - b p' + k u`` (SPEC S-1) plus first-order altitude.

    Attributes
    ----------
    a_x, b_x, k_x : float
        x axis: stiffness [1/s^2], damping [1/s], input gain [1/s^2].
    a_y, b_y, k_y : float
        y axis, the same.
    altitude_tau_s : float
        Time constant of the altitude response [s].

    """

    a_x: float
    b_x: float
    k_x: float
    a_y: float
    b_y: float
    k_y: float
    altitude_tau_s: float = 1.0

    def __post_init__(self) -> None:
        for name in _FIELDS:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'{name} must be a finite number; got {value!r}')
        for name in ('a_x', 'a_y', 'k_x', 'k_y', 'altitude_tau_s'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'{name} must be > 0; got {getattr(self, name)}')
        for name in ('b_x', 'b_y'):
            if getattr(self, name) < 0.0:
                raise ValueError(f'{name} must be >= 0; got {getattr(self, name)}')
        # Caches of discretisations keyed by the sample time (frozen dataclass: set via object).
        object.__setattr__(self, '_zoh_cache', {})

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> 'PlantModel':
        """
        Build a model from a mapping with the keys a_x, b_x, k_x, a_y, b_y, k_y[, altitude_tau_s].

        Parameters
        ----------
        values : dict
            The model's numbers.

        Returns
        -------
        PlantModel
            The model.

        """
        if not isinstance(values, dict):
            raise TypeError(f'model values must be a dict; got {type(values).__name__}')
        unknown = sorted(set(values) - set(_FIELDS))
        if unknown:
            raise ValueError(f'unknown model keys: {unknown}')
        missing = [k for k in _FIELDS[:6] if k not in values]
        if missing:
            raise ValueError(f'missing model keys: {missing}')
        kwargs = {k: float(v) for k, v in values.items()}
        return cls(**kwargs)

    @classmethod
    def from_config(cls, name: str = 'R1', path: str | Path | None = None) -> 'PlantModel':
        """
        Read model ``name`` (R1, literal or R2) from ``config/models.yaml``.

        Parameters
        ----------
        name : str
            Model entry.
        path : str | Path | None
            YAML file; None looks for the repository's ``config/models.yaml`` above this module.

        Returns
        -------
        PlantModel
            The model.

        """
        if path is None:
            path = default_models_path()
            if path is None:
                raise FileNotFoundError(
                    'config/models.yaml not found above the module; pass path= or use from_dict()')
        try:
            with open(path, encoding='utf-8') as stream:
                data = yaml.safe_load(stream)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise ModelError(f'{path}: cannot read the models file: {exc}') from None
        if not isinstance(data, dict):
            raise ModelError(f'{path}: top level must be a mapping')
        unknown = sorted(set(map(str, data)) - {'format_version', 'default', 'models'})
        if unknown:
            raise ModelError(f'{path}: unknown key {unknown[0]!r}')
        models = data.get('models', {})
        if not isinstance(models, dict) or name not in models:
            known = sorted(map(str, models)) if isinstance(models, dict) else []
            raise ModelError(f'model {name!r} not in {str(path)!r} (key models.{name}); '
                             f'known: {known}')
        try:
            return cls.from_dict(dict(models[name]))
        except (TypeError, ValueError) as exc:
            raise ModelError(f'{path}: key models.{name}: {exc}') from None

    def perturbed(self, scale_per_axis: tuple[float, float],
                  damping_scale_per_axis: tuple[float, float] = (1.0, 1.0)) -> 'PlantModel':
        """
        Return a perturbed model that keeps each axis' DC gain k/a (SPEC §9 "Model").

        Parameters
        ----------
        scale_per_axis : tuple[float, float]
            Factors (x, y) applied to a and k together (so k/a stays) and to b.
        damping_scale_per_axis : tuple[float, float]
            Extra factors (x, y) on b only (moves the damping, DC gain unchanged).

        Returns
        -------
        PlantModel
            The perturbed model.

        """
        sx, sy = (float(v) for v in scale_per_axis)
        dx, dy = (float(v) for v in damping_scale_per_axis)
        if min(sx, sy, dx, dy) <= 0.0:
            raise ValueError('perturbation factors must be > 0')
        return replace(self, a_x=self.a_x * sx, b_x=self.b_x * sx * dx, k_x=self.k_x * sx,
                       a_y=self.a_y * sy, b_y=self.b_y * sy * dy, k_y=self.k_y * sy)

    # ------------------------------------------------------------------ matrices
    def continuous(self) -> tuple[FloatArray, FloatArray]:
        """
        Return (A, B) of S-1 for the state [x, y, vx, vy] and the input [X_d, Y_d].

        Returns
        -------
        tuple of ndarray
            A (4, 4) and B (4, 2).

        """
        a = np.array([[0.0, 0.0, 1.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0],
                      [-self.a_x, 0.0, -self.b_x, 0.0],
                      [0.0, -self.a_y, 0.0, -self.b_y]])
        b = np.array([[0.0, 0.0], [0.0, 0.0], [self.k_x, 0.0], [0.0, self.k_y]])
        return a, b

    def _zoh(self, dt_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        cache = self._zoh_cache  # type: ignore[attr-defined]
        hit = cache.get(dt_s)
        if hit is not None:
            return hit
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f'dt_s must be > 0; got {dt_s}')
        a, b = self.continuous()
        b_acc = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        block = np.zeros((8, 8))
        block[:4, :4] = a
        block[:4, 4:6] = b
        block[:4, 6:8] = b_acc
        phi = scipy.linalg.expm(block * dt_s)
        result = (phi[:4, :4].copy(), phi[:4, 4:6].copy(), phi[:4, 6:8].copy())
        for m in result:
            m.setflags(write=False)
        cache[dt_s] = result
        return result

    def discretize(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """
        Return the exact zero-order-hold (A_d, B_d) via the block-matrix exponential.

        Parameters
        ----------
        dt_s : float
            Sample time [s].

        Returns
        -------
        tuple of ndarray
            A_d (4, 4) and B_d (4, 2) (read-only, cached).

        """
        ad, bd, _ = self._zoh(float(dt_s))
        return ad, bd

    def discretize_disturbance(self, dt_s: float) -> FloatArray:
        """
        Return the ZOH input matrix (4, 2) of a constant acceleration disturbance [m/s^2].

        Parameters
        ----------
        dt_s : float
            Sample time [s].

        Returns
        -------
        ndarray
            B_w (4, 2), read-only.

        """
        return self._zoh(float(dt_s))[2]

    # ------------------------------------------------------------------ simulation
    def step(self, states: FloatArray, inputs: FloatArray, dt_s: float,
             accel_mps2: FloatArray | None = None, out: FloatArray | None = None) -> FloatArray:
        """
        Advance many vehicles by one exact zero-order-hold step.

        Parameters
        ----------
        states : ndarray
            (N, 4) rows [x, y, vx, vy] [m, m/s].
        inputs : ndarray
            (N, 2) set-points [X_d, Y_d] [m].
        dt_s : float
            Step [s].
        accel_mps2 : ndarray | None
            (N, 2) extra constant acceleration over the step (disturbance) [m/s^2].
        out : ndarray | None
            (N, 4) output buffer (may not be ``states``).

        Returns
        -------
        ndarray
            (N, 4) next states.

        """
        ad, bd, bw = self._zoh(float(dt_s))
        if out is None:
            out = states @ ad.T
        else:
            np.matmul(states, ad.T, out=out)
        out += inputs @ bd.T
        if accel_mps2 is not None:
            out += accel_mps2 @ bw.T
        return out

    def step_altitude(self, z_m: FloatArray | float, z_d_m: FloatArray | float,
                      dt_s: float) -> FloatArray | float:
        """
        Advance the first-order altitude response exactly over ``dt_s`` with ``z_d`` held.

        Parameters
        ----------
        z_m : ndarray | float
            Altitude(s) [m].
        z_d_m : ndarray | float
            Altitude set-point(s) [m].
        dt_s : float
            Step [s].

        Returns
        -------
        ndarray | float
            Next altitude(s) [m].

        """
        decay = math.exp(-dt_s / self.altitude_tau_s)
        return z_d_m + (z_m - z_d_m) * decay

    def feedforward(self, position_m: FloatArray | tuple[float, float],
                    velocity_mps: FloatArray | tuple[float, float]) -> FloatArray:
        """
        Return the set-point giving zero acceleration: (a p + b v) / k per axis (SPEC §1.3).

        Parameters
        ----------
        position_m : array_like
            (..., 2) position [m].
        velocity_mps : array_like
            (..., 2) velocity [m/s].

        Returns
        -------
        ndarray
            (..., 2) set-point [m].

        """
        p = np.asarray(position_m, dtype=float)
        v = np.asarray(velocity_mps, dtype=float)
        out = np.empty(np.broadcast_shapes(p.shape, v.shape))
        out[..., 0] = (self.a_x * p[..., 0] + self.b_x * v[..., 0]) / self.k_x
        out[..., 1] = (self.a_y * p[..., 1] + self.b_y * v[..., 1]) / self.k_y
        return out

    def acceleration(self, state: FloatArray, setpoint_m: FloatArray) -> FloatArray:
        """
        Return the model's acceleration [m/s^2] for the given states and set-points.

        Parameters
        ----------
        state : ndarray
            (..., 4) [x, y, vx, vy].
        setpoint_m : ndarray
            (..., 2) [X_d, Y_d].

        Returns
        -------
        ndarray
            (..., 2) acceleration.

        """
        s = np.asarray(state, dtype=float)
        u = np.asarray(setpoint_m, dtype=float)
        out = np.empty(np.broadcast_shapes(s.shape[:-1], u.shape[:-1]) + (2,))
        out[..., 0] = -self.a_x * s[..., 0] - self.b_x * s[..., 2] + self.k_x * u[..., 0]
        out[..., 1] = -self.a_y * s[..., 1] - self.b_y * s[..., 3] + self.k_y * u[..., 1]
        return out
