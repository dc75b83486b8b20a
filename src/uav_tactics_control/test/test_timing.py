"""Pure tests of uav_tactics_control/timing.py (the controller's benchmark timing hook)."""

import json
import math

import pytest
from uav_tactics_control.timing import percentile, summarize, TickTiming

MS = 1_000_000
TICK = 20 * MS  # 50 Hz


def test_percentile_interpolates_and_validates() -> None:
    assert percentile([3.0, 1.0, 2.0], 50.0) == 2.0
    assert percentile([0.0, 10.0], 99.0) == pytest.approx(9.9)
    assert percentile([5.0], 99.0) == 5.0
    assert math.isnan(percentile([], 50.0))
    with pytest.raises(ValueError, match=r'percentile q must be in \[0, 100\], got 101'):
        percentile([1.0], 101.0)
    s = summarize([1.0, 2.0, 3.0, 4.0])
    assert s['count'] == 4 and s['median'] == 2.5 and s['max'] == 4.0


def test_constructor_validates() -> None:
    with pytest.raises(ValueError, match='inner_rate_hz must be > 0, got 0.0'):
        TickTiming(0.0, 25, True)
    with pytest.raises(ValueError, match='mpc_every must be >= 1, got 0'):
        TickTiming(50.0, 0, True)


def _lockstep_tick(t: TickTiming, k: int, recv: int, cb_delay: int, work: int,
                   mpc_index: int) -> None:
    sample = object()
    t.odom_received(sample, recv, recv + cb_delay // 2)
    t.callback_started(recv + cb_delay)
    t.setpoint_published(sample, k * TICK, recv + cb_delay + work)
    t.callback_ended(recv + cb_delay + work + 1000, k * TICK, mpc_index, 0)


def test_lockstep_latency_lateness_and_mpc_ticks() -> None:
    t = TickTiming(50.0, 25, lockstep=True)
    base = 10**18
    for k in range(60):
        _lockstep_tick(t, k, base + k * 5 * MS, cb_delay=2 * MS, work=MS, mpc_index=k // 25)
    d = t.to_dict()
    assert d['ticks'] == 60 and d['mpc_ticks'] == 3 and d['mpc_missed'] == 0
    assert d['odom_unused'] == 0 and d['inner_missed'] == 0
    assert d['summary_ms']['latency']['median'] == pytest.approx(3.0)
    assert d['summary_ms']['latency_cb']['median'] == pytest.approx(2.0)
    assert d['summary_ms']['lateness']['p99'] == pytest.approx(2.0)
    assert d['rows']['mpc'][0] == 1 and d['rows']['mpc'][1] == 0 and d['rows']['mpc'][25] == 1
    assert d['summary_ms']['callback_mpc']['count'] == 3


def test_reused_and_superseded_samples() -> None:
    t = TickTiming(50.0, 25, lockstep=False)
    a, b = object(), object()
    t.odom_received(a, 100 * MS, 101 * MS)
    t.odom_received(b, 110 * MS, 111 * MS)  # a was never used
    t.callback_started(115 * MS, TICK)
    t.setpoint_published(b, TICK, 116 * MS)
    t.callback_started(135 * MS, 2 * TICK)
    t.setpoint_published(b, 2 * TICK, 136 * MS)  # b again: no latency
    d = t.to_dict()
    assert d['odom_unused'] == 1
    assert d['rows']['latency_us'] == [6000, None]


def test_free_running_lateness_from_the_clock_and_missed_ticks() -> None:
    t = TickTiming(50.0, 5, lockstep=False)
    for k in range(1, 4):
        t.clock_received(k * TICK, 1000 * MS + k * 20 * MS)
    t.callback_started(1000 * MS + 20 * MS + 3 * MS, 1 * TICK)  # tick 1, 3 ms late
    t.callback_ended(0, TICK, 0, 0)
    t.callback_started(1000 * MS + 60 * MS + 1 * MS, 3 * TICK)  # serves 2 (21 ms late), skips 3
    d = t.to_dict()
    assert d['inner_missed'] == 1
    t2 = TickTiming(50.0, 5, lockstep=False)
    t2.clock_received(TICK, 500 * MS)
    t2.callback_started(507 * MS, TICK)
    t2.setpoint_published(None, TICK, 508 * MS)
    t2.clock_received(2 * TICK, 520 * MS)
    t2.callback_started(541 * MS, 3 * TICK)  # serves tick 2 (due at 520), skips 3
    t2.setpoint_published(None, 3 * TICK, 542 * MS)
    t2.clock_received(3 * TICK, 530 * MS)
    assert t2.to_dict()['rows']['lateness_us'] == [7000, 21000]
    assert t2.inner_missed == 1
    # The timer ran on a /clock that the timing subscription had not taken yet: filled later.
    t3 = TickTiming(50.0, 5, lockstep=False)
    t3.callback_started(507 * MS, TICK)
    t3.setpoint_published(None, TICK, 508 * MS)
    assert t3.rows['lateness_us'] == [None]
    t3.clock_received(TICK, 503 * MS)
    assert t3.rows['lateness_us'] == [4000]


def test_late_and_skipped_mpc_periods() -> None:
    t = TickTiming(50.0, 5, lockstep=False)
    t.callback_ended(0, 0, 0, 0)          # period 0 at its first tick
    t.callback_ended(0, 6 * TICK, 1, 0)   # period 1 one tick late
    t.callback_ended(0, 20 * TICK, 4, 0)  # periods 2 and 3 without a solve
    t.callback_ended(0, 21 * TICK, 4, 0)  # same period: nothing new
    d = t.to_dict()
    assert (d['mpc_ticks'], d['mpc_late'], d['mpc_skipped'], d['mpc_missed']) == (3, 1, 2, 3)


def test_write_is_json_with_extra_fields(tmp_path) -> None:
    t = TickTiming(50.0, 25, lockstep=True)
    _lockstep_tick(t, 0, 10**18, MS, MS, 0)
    path = t.write(tmp_path / 'timing', 'uav1_mpc_controller_1', {'pid': 1})
    data = json.loads(path.read_text(encoding='utf-8'))
    assert data['pid'] == 1 and data['ticks'] == 1 and data['format'].startswith('uav_tactics')
    assert not list((tmp_path / 'timing').glob('.*.tmp'))
