"""
Turn a bag into numpy time series per UAV and target (the input of the criteria and figures).

Pure module (rosbags + numpy + yaml). Times are mission times [s]: header stamps minus the stamp
of /mission/start (0 in simulation). In lockstep the sim re-publishes the odometry of a tick while
it waits, so every series keeps the first message of each header stamp only. Odometry twists
(REP 105: in the child frame) are rotated into the world frame with the pose's yaw.
"""

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from uav_tactics_control.scenario import Scenario, scenario_from_dict
from uav_tactics_tools.bagio import bag_custom_data, make_typestore
import yaml

__all__ = ['RunData', 'Series', 'load_run']

Series = dict[str, npt.NDArray[np.float64]]

FORMATION = 0
ENCIRCLEMENT = 1


def _stamp(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


@dataclasses.dataclass
class RunData:
    """Everything the report needs from one run."""

    scenario: Scenario
    mission_start_s: float
    odom: dict[int, Series]
    targets: dict[int, Series]
    setpoints: dict[int, Series]
    tactics: dict[int, Series]
    states: dict[int, Series]
    topic_counts: dict[str, int]
    custom_data: dict[str, str]

    @property
    def end_s(self) -> float:
        """Return the last odometry time of the run [s]."""
        ends = [float(s['t'][-1]) for s in self.odom.values() if len(s['t'])]
        return max(ends) if ends else 0.0

    def switch_time(self, uav_id: int) -> float | None:
        """Return when UAV ``uav_id`` started executing ENCIRCLEMENT (tactic_since), if ever."""
        tac = self.tactics.get(uav_id)
        if tac is None or not len(tac['t']):
            return None
        idx = np.flatnonzero(tac['tactic'] == ENCIRCLEMENT)
        if not len(idx):
            return None
        return float(tac['since'][idx[0]])

    def excluding(self, start_s: float, end_s: float) -> 'RunData':
        """
        Return a copy without the samples stamped in [start_s, end_s] (e.g. a respawn window).

        Tactic messages are kept (t_s and the executed-tactic pattern stay measurable).
        """
        def cut(groups: dict[int, Series]) -> dict[int, Series]:
            out = {}
            for key, series in groups.items():
                keep = (series['t'] < start_s) | (series['t'] > end_s)
                out[key] = {k: v[keep] for k, v in series.items()}
            return out
        return dataclasses.replace(self, odom=cut(self.odom), targets=cut(self.targets),
                                   setpoints=cut(self.setpoints), states=cut(self.states))

    def first_switch_time(self) -> float | None:
        """Return the earliest switch time of any UAV, if any switched."""
        times = [t for t in (self.switch_time(u) for u in self.odom) if t is not None]
        return min(times) if times else None


def _rows_to_series(rows: list[tuple[float, ...]], names: tuple[str, ...]) -> Series:
    if not rows:
        return {n: np.zeros(0) for n in names}
    rows.sort(key=lambda r: r[0])
    arr = np.array(rows, dtype=np.float64)
    _, first = np.unique(arr[:, 0], return_index=True)
    arr = arr[np.sort(first)]
    return {n: arr[:, k] for k, n in enumerate(names)}


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# recv: the recorder's log time of the message (its reception, on the recorder's clock)
ODOM_FIELDS = ('t', 'x', 'y', 'z', 'vx', 'vy', 'recv')
SETPOINT_FIELDS = ('t', 'x', 'y', 'z')
TACTIC_FIELDS = ('t', 'tactic', 'since', 'wish', 'fuzzy', 'known', 'distance', 'encircling',
                 'capacity')
STATE_FIELDS = ('t', 'mode', 'reason', 'blend', 'solver_ok', 'solve_time_us', 'cost',
                'state_age_s', 'radius', 'angular_speed', 'lead_gap', 'lag_gap', 'sep_err')


def load_run(bag_dir: Path, scenario: Scenario | None = None, typestore: Any = None) -> RunData:
    """
    Read a bag into :class:`RunData`.

    Parameters
    ----------
    bag_dir
        The bag folder.
    scenario
        Default: the scenario stored in the bag (custom_data ``scenario``), so a report needs
        the bag alone.
    typestore
        Default :func:`uav_tactics_tools.bagio.make_typestore`.

    """
    from rosbags.highlevel import AnyReader
    bag_dir = Path(bag_dir)
    custom = bag_custom_data(bag_dir)
    if scenario is None:
        if 'scenario' not in custom:
            raise ValueError(f'{bag_dir}: the bag holds no scenario (custom_data "scenario")')
        scenario = scenario_from_dict(yaml.safe_load(custom['scenario']),
                                      f'{bag_dir}/metadata.yaml:custom_data.scenario')
    store = typestore if typestore is not None else make_typestore()
    odom: dict[int, list] = {}
    targets: dict[int, list] = {}
    setpoints: dict[int, list] = {}
    tactics: dict[int, list] = {}
    states: dict[int, list] = {}
    starts: list[float] = []
    counts: dict[str, int] = {}
    with AnyReader([bag_dir], default_typestore=store) as reader:
        for conn, log_ns, raw in reader.messages():
            topic = conn.topic
            counts[topic] = counts.get(topic, 0) + 1
            parts = topic.strip('/').split('/')
            head, leaf = parts[0], parts[-1]
            if topic == '/mission/start':
                starts.append(_stamp(reader.deserialize(raw, conn.msgtype).stamp))
                continue
            if head.startswith('uav') and head[3:].isdigit():
                uid = int(head[3:])
                msg = reader.deserialize(raw, conn.msgtype)
                t = _stamp(msg.header.stamp)
                if leaf == 'odom':
                    p = msg.pose.pose.position
                    yaw = _yaw(msg.pose.pose.orientation)
                    v = msg.twist.twist.linear
                    c, s = math.cos(yaw), math.sin(yaw)
                    odom.setdefault(uid, []).append(
                        (t, p.x, p.y, p.z, c * v.x - s * v.y, s * v.x + c * v.y,
                         1e-9 * log_ns))
                elif leaf == 'setpoint':
                    setpoints.setdefault(uid, []).append((t, msg.point.x, msg.point.y,
                                                          msg.point.z))
                elif leaf == 'tactic':
                    tactics.setdefault(uid, []).append((
                        t, msg.tactic, _stamp(msg.tactic_since), float(msg.wish),
                        msg.fuzzy_output, float(msg.target_known), msg.distance_m,
                        float(getattr(msg, 'encircling_count', 0)),
                        float(getattr(msg, 'capacity', 0))))
                elif leaf == 'controller_state':
                    states.setdefault(uid, []).append((
                        t, msg.mode, msg.reason, msg.blend, float(msg.solver_ok),
                        msg.solve_time_us, msg.cost, msg.state_age_s, msg.radius_m,
                        msg.angular_speed_radps, msg.lead_gap_rad, msg.lag_gap_rad,
                        msg.separation_error_m))
            elif head.startswith('target') and head[6:].isdigit() and leaf == 'odom':
                msg = reader.deserialize(raw, conn.msgtype)
                p = msg.pose.pose.position
                yaw = _yaw(msg.pose.pose.orientation)
                v = msg.twist.twist.linear
                c, s = math.cos(yaw), math.sin(yaw)
                targets.setdefault(int(head[6:]), []).append(
                    (_stamp(msg.header.stamp), p.x, p.y, p.z, c * v.x - s * v.y,
                     s * v.x + c * v.y, 1e-9 * log_ns))
    t0 = min(starts) if starts else 0.0

    def shift(series: Series, *keys: str) -> Series:
        for k in keys:
            series[k] = series[k] - t0
        return series
    return RunData(
        scenario=scenario, mission_start_s=t0,
        odom={u: shift(_rows_to_series(r, ODOM_FIELDS), 't', 'recv')
              for u, r in sorted(odom.items())},
        targets={j: shift(_rows_to_series(r, ODOM_FIELDS), 't', 'recv')
                 for j, r in sorted(targets.items())},
        setpoints={u: shift(_rows_to_series(r, SETPOINT_FIELDS), 't')
                   for u, r in sorted(setpoints.items())},
        tactics={u: shift(_rows_to_series(r, TACTIC_FIELDS), 't', 'since')
                 for u, r in sorted(tactics.items())},
        states={u: shift(_rows_to_series(r, STATE_FIELDS), 't')
                for u, r in sorted(states.items())},
        topic_counts=counts, custom_data=custom)
