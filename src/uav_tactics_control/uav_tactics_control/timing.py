"""
Per-tick timing of one controller for the graph benchmark (bench/graph.py); pure, no rclpy.

The node (``mpc_node.py``, parameter ``timing_output_dir``) feeds wall-clock instants on the
system clock [ns] (``time.time_ns()``: the clock of DDS's ``received_timestamp``) and writes
:meth:`TickTiming.to_dict` as JSON at shutdown. Definitions (one row per published setpoint):

- ``latency``: from the DDS reception of an own odometry sample (``received_timestamp`` of the
  subscription's message info) to the publish call of the first setpoint computed from it;
  ``latency_cb`` is the same from the start of the odometry callback (without the executor's
  queueing). A setpoint computed again from an already used sample has no latency; a sample
  superseded before any tick used it is counted in ``odom_unused``.
- ``lateness``: how late the tick callback started after the tick became due. Free running
  (ROS-time timer on sim time): due at the DDS reception of the first ``/clock`` message that
  reached the tick (the earliest tick not served yet, since rcl runs a late timer once and skips
  the periods it missed, counted in ``inner_missed``). Lockstep (a tick is due when its own
  odometry arrives): from the reception of that odometry sample to the start of the callback.
- ``callback``: duration of the tick callback (setpoint, and the MPC solve on MPC ticks).
- MPC ticks: ``mpc_skipped`` counts MPC periods without any solve, ``mpc_late`` solves that ran
  at a later inner tick than the first of their period; ``mpc_missed`` is their sum.
"""

import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

__all__ = ['TickTiming', 'percentile', 'summarize']

_NS = 1_000_000_000


def percentile(values: Sequence[float], q: float) -> float:
    """
    Return the q-th percentile of ``values``, linear between order statistics.

    ``q`` is in [0, 100] (else ValueError); NaN for an empty sequence.
    """
    if not 0.0 <= q <= 100.0:
        raise ValueError(f'percentile q must be in [0, 100], got {q}')
    data = sorted(values)
    if not data:
        return math.nan
    pos = (len(data) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(data) - 1)
    return data[lo] + (data[hi] - data[lo]) * (pos - lo)


def summarize(values: Sequence[float]) -> dict[str, float | int]:
    """Return ``{count, median, p99, max}`` of ``values`` (NaN statistics when empty)."""
    return {'count': len(values), 'median': percentile(values, 50.0),
            'p99': percentile(values, 99.0), 'max': max(values) if values else math.nan}


class TickTiming:
    """
    Collect the per-tick timing of one controller (see the module doc for the definitions).

    Parameters
    ----------
    inner_rate_hz
        Inner-loop rate [Hz].
    mpc_every
        Inner-loop ticks per MPC tick.
    lockstep
        True when ticks are driven by the own odometry, False for a ROS-time timer.

    """

    def __init__(self, inner_rate_hz: float, mpc_every: int, lockstep: bool) -> None:
        if not (inner_rate_hz > 0.0 and math.isfinite(inner_rate_hz)):
            raise ValueError(f'inner_rate_hz must be > 0, got {inner_rate_hz}')
        if mpc_every < 1:
            raise ValueError(f'mpc_every must be >= 1, got {mpc_every}')
        self.inner_rate_hz = float(inner_rate_hz)
        self.mpc_every = int(mpc_every)
        self.lockstep = bool(lockstep)
        self.rows: dict[str, list[Any]] = {'tick': [], 'lateness_us': [], 'latency_us': [],
                                           'latency_cb_us': [], 'callback_us': [], 'mpc': []}
        self.inner_missed = 0
        self.mpc_skipped = 0
        self.mpc_late = 0
        self.mpc_ticks = 0
        self.odom_unused = 0
        self._pending: tuple[object, int, int] | None = None  # sample, received, callback
        self._due_ns: dict[int, int] = {}  # free running: tick -> reception of its /clock
        self._clock_tick = -1
        self._late_fill: list[int] | None = None  # [tick, callback start, row] of an unknown due
        self._served = -1
        self._cb_start = 0
        self._cb_lateness: int | None = None
        self._cb_row = False
        self._mpc_index: int | None = None
        self._mpc_origin: int | None = None

    def tick_index(self, stamp_ns: int) -> int:
        """Return the inner-loop tick k that a sim time has reached (1e-6 tick tolerance)."""
        return math.floor(stamp_ns * self.inner_rate_hz / _NS + 1e-6)

    # ---- inputs
    def odom_received(self, sample: object, received_ns: int, callback_ns: int) -> None:
        """Record an accepted own odometry sample (``received_ns`` 0: unknown, the callback's)."""
        if self._pending is not None:
            self.odom_unused += 1
        self._pending = (sample, received_ns or callback_ns, callback_ns)

    def clock_received(self, clock_ns: int, received_ns: int) -> None:
        """Record a /clock message (free running): the ticks it reaches are due from now."""
        k = self.tick_index(clock_ns)
        if k <= self._clock_tick:
            return
        fill = self._late_fill
        if fill is not None and self._clock_tick < fill[0] <= k:
            # The timer ran on this /clock before its reception reached us (two readers).
            if fill[2] >= 0:
                self.rows['lateness_us'][fill[2]] = max(fill[1] - received_ns, 0) // 1000
            self._late_fill = None
        first = max(self._clock_tick + 1, self._served + 1, k - 1000)
        for j in range(first, k + 1):
            self._due_ns[j] = received_ns
        self._clock_tick = k

    def callback_started(self, wall_ns: int, sim_now_ns: int | None = None) -> None:
        """Start a tick callback (``sim_now_ns``: the ROS time seen by a timer callback)."""
        self._cb_start = wall_ns
        self._cb_lateness = None
        self._cb_row = False
        if self.lockstep or sim_now_ns is None:
            return
        k = self.tick_index(sim_now_ns)
        if k <= self._served:
            return
        first = self._served + 1 if self._served >= 0 else k
        due = self._due_ns.get(first)
        if due is not None:
            self._cb_lateness = wall_ns - due
        elif first > self._clock_tick:
            self._late_fill = [first, wall_ns, -1]
        if self._served >= 0:
            self.inner_missed += k - first
        for j in [j for j in self._due_ns if j <= k]:
            del self._due_ns[j]
        self._served = k

    def setpoint_published(self, sample: object, tick_ns: int, wall_ns: int) -> None:
        """Record the setpoint of tick ``tick_ns`` computed from the own sample ``sample``."""
        latency = latency_cb = None
        lateness = self._cb_lateness
        pending = self._pending
        if pending is not None and pending[0] is sample:
            latency = wall_ns - pending[1]
            latency_cb = wall_ns - pending[2]
            if self.lockstep:
                lateness = self._cb_start - pending[1]
            self._pending = None
        rows = self.rows
        rows['tick'].append(self.tick_index(tick_ns))
        rows['lateness_us'].append(None if lateness is None else lateness // 1000)
        rows['latency_us'].append(None if latency is None else latency // 1000)
        rows['latency_cb_us'].append(None if latency_cb is None else latency_cb // 1000)
        rows['callback_us'].append(None)
        rows['mpc'].append(0)
        self._cb_row = True
        if self._late_fill is not None and self._late_fill[2] < 0:
            self._late_fill[2] = len(rows['tick']) - 1

    def callback_ended(self, wall_ns: int, answered_ns: int, mpc_index: int,
                       mpc_origin_ns: int | None) -> None:
        """End a tick callback: its duration, and whether it started an MPC period."""
        if self._cb_row:
            self.rows['callback_us'][-1] = (wall_ns - self._cb_start) // 1000
        if mpc_origin_ns is None or mpc_index < -(1 << 60):
            return
        if mpc_origin_ns != self._mpc_origin:
            self._mpc_origin = mpc_origin_ns
            self._mpc_index = None
        if mpc_index == self._mpc_index:
            return
        if self._mpc_index is not None and mpc_index > self._mpc_index:
            self.mpc_skipped += mpc_index - self._mpc_index - 1
        self._mpc_index = mpc_index
        self.mpc_ticks += 1
        k = round((answered_ns - mpc_origin_ns) * self.inner_rate_hz / _NS)
        if k % self.mpc_every != 0:
            self.mpc_late += 1
        if self._cb_row:
            self.rows['mpc'][-1] = 1

    # ---- output
    def to_dict(self) -> dict[str, Any]:
        """Return the counters, summaries [ms] and the raw rows [us]."""
        rows = self.rows

        def ms(name: str, mpc: int | None = None) -> dict[str, float | int]:
            vals = [v / 1000.0 for v, m in zip(rows[name], rows['mpc'])
                    if v is not None and (mpc is None or m == mpc)]
            return summarize(vals)
        return {
            'format': 'uav_tactics tick timing 1', 'lockstep': self.lockstep,
            'inner_rate_hz': self.inner_rate_hz, 'mpc_every': self.mpc_every,
            'ticks': len(rows['tick']), 'inner_missed': self.inner_missed,
            'mpc_ticks': self.mpc_ticks, 'mpc_skipped': self.mpc_skipped,
            'mpc_late': self.mpc_late, 'mpc_missed': self.mpc_skipped + self.mpc_late,
            'odom_unused': self.odom_unused,
            'summary_ms': {'latency': ms('latency_us'), 'latency_cb': ms('latency_cb_us'),
                           'lateness': ms('lateness_us'),
                           'callback_inner': ms('callback_us', 0),
                           'callback_mpc': ms('callback_us', 1)},
            'rows': rows,
        }

    def write(self, folder: str | Path, name: str, extra: dict[str, Any] | None = None) -> Path:
        """Write :meth:`to_dict` (plus ``extra``) as ``<folder>/<name>.json``, atomically."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f'{name}.json'
        tmp = folder / f'.{name}.json.tmp'
        data = self.to_dict()
        data.update(extra or {})
        tmp.write_text(json.dumps(data, separators=(',', ':')), encoding='utf-8')
        os.replace(tmp, path)
        return path
