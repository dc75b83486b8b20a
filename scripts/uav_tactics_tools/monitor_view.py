"""
The monitor's per-UAV state and its rich table (pure: no rclpy).

:class:`UavView` keeps the newest values of one UAV's topics and the arrival times of its
messages; :func:`render` turns the views into a ``rich.table.Table``.
"""

import collections
import dataclasses
import math

from rich.table import Table

__all__ = ['MODES', 'TACTICS', 'UavView', 'render']

MODES = ('HOVER', 'FORMATION', 'BLENDING', 'ENCIRCLEMENT', 'FAILSAFE')
TACTICS = ('FORMATION', 'ENCIRCLEMENT')
RATE_WINDOW_S = 2.0
STREAMS = ('odom', 'setpoint', 'tactic', 'state')


@dataclasses.dataclass
class UavView:
    """Newest values of one UAV (NaN or '' until seen)."""

    uav_id: int
    tactic: int = -1
    wish: bool | None = None
    fuzzy: float = math.nan
    mode: int = -1
    reason: str = ''
    radius_m: float = math.nan
    angular_speed_radps: float = math.nan
    separation_error_m: float = math.nan
    solve_time_us: float = math.nan
    distance_m: float = math.nan
    position: tuple[float, float] = (math.nan, math.nan)
    arrivals: dict[str, collections.deque] = dataclasses.field(
        default_factory=lambda: {s: collections.deque(maxlen=2000) for s in STREAMS})
    stamps: dict[str, float] = dataclasses.field(default_factory=dict)

    def arrived(self, stream: str, wall_s: float, stamp_s: float) -> None:
        """Record a message of ``stream`` received at ``wall_s`` with header stamp ``stamp_s``."""
        self.arrivals[stream].append(wall_s)
        self.stamps[stream] = stamp_s

    def rate_hz(self, stream: str, now_s: float) -> float:
        """Return the message rate of ``stream`` over the last RATE_WINDOW_S of wall time."""
        q = self.arrivals[stream]
        while q and q[0] < now_s - RATE_WINDOW_S:
            q.popleft()
        return len(q) / RATE_WINDOW_S

    def age_s(self, stream: str, now_s: float) -> float:
        """Return the wall time since the last message of ``stream`` (NaN if never)."""
        q = self.arrivals[stream]
        return now_s - q[-1] if q else math.nan


def _f(value: float, digits: int = 3) -> str:
    return '-' if value is None or not math.isfinite(value) else f'{value:.{digits}f}'


def _name(names: tuple[str, ...], index: int) -> str:
    return names[index] if 0 <= index < len(names) else '-'


def render(views: list[UavView], now_s: float, sim_time_s: float | None = None,
           title: str = 'uav_tactics') -> Table:
    """Return the monitor table: one row per UAV."""
    clock = f'sim time {sim_time_s:.2f} s' if sim_time_s is not None else 'wall clock'
    table = Table(title=f'{title} ({clock})', expand=False)
    for col in ('UAV', 'tactic', 'wish', 'fuzzy', 'mode', 'd [m]', 'r [m]', 'phi_dot [rad/s]',
                'sep err [m]', 'solve [us]', 'odom/sp/tac/state [Hz]', 'age odom/sp [s]'):
        table.add_column(col, justify='right' if col not in ('tactic', 'mode') else 'left')
    for v in views:
        mode = _name(MODES, v.mode) + (f' ({v.reason})' if v.reason else '')
        rates = '/'.join(f'{v.rate_hz(s, now_s):.0f}' for s in STREAMS)
        ages = '/'.join(_f(v.age_s(s, now_s), 2) for s in ('odom', 'setpoint'))
        wish = '-' if v.wish is None else ('yes' if v.wish else 'no')
        table.add_row(f'uav{v.uav_id}', _name(TACTICS, v.tactic), wish, _f(v.fuzzy, 2), mode,
                      _f(v.distance_m, 2), _f(v.radius_m), _f(v.angular_speed_radps),
                      _f(v.separation_error_m), _f(v.solve_time_us, 0), rates, ages)
    return table
