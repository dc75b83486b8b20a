"""
Write a synthetic bag of the paper scenario with known criteria values (tests and figure checks).

Pure module (rosbags + numpy). The run is ideal by construction: three UAVs in line abreast
(slots 1.7 m apart) at 0.2 m/s along +x (S1, S2 errors 0), UAV1 switches at t_s = 75 s
(d = 5 m) and converges exponentially to r = 1 m, phi_dot = 0.15 rad/s about the target at
(20, 2); UAV2 and UAV3 keep formation; UAV1's cost decays monotonically after t_s.
``faults`` inject known violations.
"""

import math
from pathlib import Path
from typing import Any

import numpy as np

from uav_tactics_tools.bagio import make_typestore, SplitBagWriter
from uav_tactics_tools.topics import contract_topics

__all__ = ['T_SWITCH_S', 'write_synthetic_bag']

T_SWITCH_S = 75.0
TARGET = (20.0, 2.0)


def _state(uav: int, t: float, t_s: float, y_shift: float) -> tuple[float, ...]:
    """Return (x, y, vx, vy) of a UAV at time t."""
    y0 = 2.0 - 1.7 * (uav - 1)
    if uav != 1 or t < t_s:
        return (0.2 * t, y0 + y_shift, 0.2, 0.0)
    tau = t - t_s
    r = 1.0 + 4.0 * math.exp(-tau / 8.0)
    rdot = -0.5 * math.exp(-tau / 8.0)
    # phi_dot = 0.15 (1 - exp(-tau / 3)), phi(0) = pi
    phi = math.pi + 0.15 * (tau - 3.0 * (1.0 - math.exp(-tau / 3.0)))
    phidot = 0.15 * (1.0 - math.exp(-tau / 3.0))
    x = TARGET[0] + r * math.cos(phi)
    y = TARGET[1] + r * math.sin(phi)
    return (x, y, rdot * math.cos(phi) - r * phidot * math.sin(phi),
            rdot * math.sin(phi) + r * phidot * math.cos(phi))


def _filled(store: Any, cls: Any, **fields: Any) -> Any:
    """Build ``cls`` with ``fields``; base-type fields not given get 0, False or ''."""
    for name, (kind, spec) in store.fielddefs[cls.__msgtype__][1]:
        if name not in fields and getattr(kind, 'name', '') == 'BASE':
            base = spec[0]
            fields[name] = '' if base == 'string' else (False if base == 'bool' else
                                                        (0.0 if base.startswith('float')
                                                         else 0))
    return cls(**fields)


def write_synthetic_bag(bag_dir: Path, scenario_file: Path, duration_s: float = 240.0,
                        faults: dict[str, Any] | None = None, split_every_s: float = 60.0,
                        root: Path | None = None) -> dict[str, int]:
    """
    Write the synthetic run into ``bag_dir``; return the message count per topic.

    Parameters
    ----------
    bag_dir
        Bag folder to create.
    scenario_file
        The scenario stored in the bag (its criteria are what the report measures).
    duration_s
        Mission length [s].
    faults
        ``{'uav3_y_shift_m': (t_from, t_to, dy)}`` shifts UAV3 sideways over a window (S1 error
        = dy); ``{'nan_setpoint_at_s': t}`` makes UAV2's setpoint NaN at t (BOX, one bad).
    split_every_s
        Split the bag every this many seconds of mission time.
    root
        Workspace root (for the message definitions).

    """
    faults = faults or {}
    store = make_typestore(root)
    types = store.types
    header = types['std_msgs/msg/Header']
    stamp_t = types['builtin_interfaces/msg/Time']
    point = types['geometry_msgs/msg/Point']
    vec = types['geometry_msgs/msg/Vector3']
    quat = types['geometry_msgs/msg/Quaternion']
    pose = types['geometry_msgs/msg/Pose']
    pose_cov = types['geometry_msgs/msg/PoseWithCovariance']
    twist = types['geometry_msgs/msg/Twist']
    twist_cov = types['geometry_msgs/msg/TwistWithCovariance']
    odom_t = types['nav_msgs/msg/Odometry']
    point_st = types['geometry_msgs/msg/PointStamped']
    tactic_t = types['uav_tactics_msgs/msg/TacticDecision']
    state_t = types['uav_tactics_msgs/msg/ControllerState']
    clock_t = types['rosgraph_msgs/msg/Clock']
    cov = np.zeros(36, dtype=np.float64)
    topics = contract_topics((1, 2, 3), (1,))
    writer = SplitBagWriter(Path(bag_dir), [(t.name, t.msgtype, t.qos) for t in topics], store,
                            {'scenario': Path(scenario_file).read_text(encoding='utf-8'),
                             'scenario_name': 'synthetic', 'git_commit': 'synthetic'})
    writer.open()

    def stamp(k: int) -> Any:
        ns = k * 20_000_000
        return stamp_t(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def put(topic: str, k: int, msg: Any) -> None:
        writer.write(topic, k * 20_000_000, store.serialize_cdr(msg, msg.__msgtype__))

    def odom(k: int, frame: str, x: float, y: float, vx: float, vy: float) -> Any:
        return odom_t(
            header=header(stamp=stamp(k), frame_id='world'), child_frame_id=frame,
            pose=pose_cov(pose=pose(position=point(x=x, y=y, z=1.0),
                                    orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0)),
                          covariance=cov),
            twist=twist_cov(twist=twist(linear=vec(x=vx, y=vy, z=0.0),
                                        angular=vec(x=0.0, y=0.0, z=0.0)), covariance=cov))

    put('/mission/start', 0, header(stamp=stamp(0), frame_id='world'))
    n_ticks = int(round(duration_s * 50.0))
    shift = faults.get('uav3_y_shift_m')
    nan_at = faults.get('nan_setpoint_at_s')
    split_k = int(round(split_every_s * 50.0))
    nan = math.nan
    for k in range(n_ticks + 1):
        t = k / 50.0
        put('/clock', k, clock_t(clock=stamp(k)))
        put('/target1/odom', k, odom(k, 'target1/base_link', TARGET[0], TARGET[1], 0.0, 0.0))
        for u in (1, 2, 3):
            dy = shift[2] if (shift and u == 3 and shift[0] <= t <= shift[1]) else 0.0
            x, y, vx, vy = _state(u, t, T_SWITCH_S, dy)
            put(f'/uav{u}/odom', k, odom(k, f'uav{u}/base_link', x, y, vx, vy))
            sx, sy = x, y
            if nan_at is not None and u == 2 and k == int(round(nan_at * 50.0)):
                sx = nan
            put(f'/uav{u}/setpoint', k, point_st(header=header(stamp=stamp(k), frame_id='world'),
                                                 point=point(x=sx, y=sy, z=1.0)))
            if k % 25 == 0:
                enc = u == 1 and t >= T_SWITCH_S
                d = math.hypot(x - TARGET[0], y - TARGET[1])
                since = stamp(int(T_SWITCH_S * 50)) if enc else stamp(0)
                put(f'/uav{u}/tactic', k, _filled(store, tactic_t,
                    header=header(stamp=stamp(k), frame_id='world'), uav_id=u,
                    tactic=1 if enc else 0, tactic_since=since, wish=u == 1 or d < 3.0,
                    position=point(x=x, y=y, z=1.0), fuzzy_output=0.8 if u == 1 else 0.6,
                    target_known=True, target_id=1, threat=0.2, importance=0.9, distance_m=d,
                    target_position=point(x=TARGET[0], y=TARGET[1], z=0.0),
                    target_velocity=vec(x=0.0, y=0.0, z=0.0), target_stamp=stamp(k),
                    encircling_count=1 if t >= T_SWITCH_S else 0, capacity=1))
                tau = t - T_SWITCH_S
                cost = 100.0 * math.exp(-tau / 10.0) if enc else 10.0
                r = math.hypot(x - TARGET[0], y - TARGET[1]) if enc else nan
                put(f'/uav{u}/controller_state', k, _filled(store, state_t,
                    header=header(stamp=stamp(k), frame_id='world'), uav_id=u,
                    mode=3 if enc else 1, reason=0, failsafe_reason='', blend=1.0 if enc else 0.0,
                    solver_ok=True, solver_status='solved', solve_time_us=800.0 + 100.0 * u,
                    cost=cost, state_age_s=0.0, radius_m=r,
                    angular_speed_radps=0.15 if enc else nan, lead_gap_rad=nan,
                    lag_gap_rad=nan, separation_error_m=nan if enc else 0.0))
        if k and k % split_k == 0:
            writer.split()
    writer.close()
    return writer.totals()
