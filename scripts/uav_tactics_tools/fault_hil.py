"""
HIL-tier fault hooks: drop and restore a Gumstix link (``gumstix_drop``) on 127.0.0.1.

The sim has no Gumstix, so this fault exists on the HIL tier only (launch_lab.py --hil). A
:class:`CuttableProxy` is put between a UAV's ``qball_driver`` (Gumstix client role) and its
``fake_gumstix`` (server): the driver's ``gumstix_uri`` is pointed at the proxy
(:func:`proxy_port`), which forwards both ways until the fault's window, then closes both
connections and refuses new ones for ``duration_s`` (the link is down: the driver sees the peer
go away and reconnects with backoff; the emulated vehicle keeps flying on its last setpoint and
keeps being seen by fake_motive), then accepts again. The window is in mission time: the
:class:`MissionClock` waits for the latched ``/mission/start`` (lab runs use system time).
Events are written to ``<run>/hil_faults.json``.
"""

import json
from pathlib import Path
import selectors
import socket
import threading
import time
from typing import Any

__all__ = ['CuttableProxy', 'MissionClock', 'proxy_port', 'start_gumstix_faults']

LOOPBACK = '127.0.0.1'
PROXY_BASE_PORT = 18300


def proxy_port(uav_id: int) -> int:
    """Return the proxy's port of UAV ``uav_id`` (127.0.0.1)."""
    return PROXY_BASE_PORT + int(uav_id)


class CuttableProxy:
    """A TCP forwarder on 127.0.0.1 whose link can be cut for a while."""

    def __init__(self, listen_port: int, target_port: int) -> None:
        self._listen_port = listen_port
        self._target_port = target_port
        self._cut_until = 0.0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.accepted = 0
        self.cuts = 0
        self._thread = threading.Thread(target=self._run, name=f'proxy-{listen_port}',
                                        daemon=True)

    def start(self) -> None:
        """Start forwarding (a daemon thread)."""
        self._thread.start()

    def stop(self) -> None:
        """Stop the proxy and close everything."""
        self._stop.set()
        self._thread.join(timeout=2.0)

    def cut(self, duration_s: float) -> None:
        """Drop the link now and refuse connections for ``duration_s``."""
        with self._lock:
            self._cut_until = time.monotonic() + duration_s
            self.cuts += 1

    def _is_cut(self) -> bool:
        with self._lock:
            return time.monotonic() < self._cut_until

    def _listen(self) -> socket.socket:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((LOOPBACK, self._listen_port))
        srv.listen(1)
        srv.setblocking(False)
        return srv

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        srv: socket.socket | None = None
        pairs: dict[socket.socket, socket.socket] = {}

        def close_all() -> None:
            for s in list(pairs):
                try:
                    sel.unregister(s)
                except (KeyError, ValueError):
                    pass
                s.close()
            pairs.clear()

        try:
            while not self._stop.is_set():
                if self._is_cut():
                    close_all()
                    if srv is not None:
                        sel.unregister(srv)
                        srv.close()
                        srv = None
                    time.sleep(0.02)
                    continue
                if srv is None:
                    try:
                        srv = self._listen()
                    except OSError:
                        time.sleep(0.1)
                        continue
                    sel.register(srv, selectors.EVENT_READ)
                for key, _ in sel.select(timeout=0.05):
                    s = key.fileobj
                    if s is srv:
                        try:
                            client, _addr = srv.accept()
                            upstream = socket.create_connection(
                                (LOOPBACK, self._target_port), timeout=1.0)
                        except OSError:
                            continue
                        self.accepted += 1
                        for a, b in ((client, upstream), (upstream, client)):
                            a.setblocking(False)
                            pairs[a] = b
                            sel.register(a, selectors.EVENT_READ)
                        continue
                    peer = pairs.get(s)
                    if peer is None:
                        continue
                    try:
                        data = s.recv(65536)
                        if data:
                            peer.setblocking(True)
                            peer.sendall(data)
                            peer.setblocking(False)
                            continue
                    except OSError:
                        pass
                    close_all()  # one side went away: drop the pair
        finally:
            close_all()
            if srv is not None:
                srv.close()


class MissionClock:
    """Wait for the latched /mission/start (own rclpy context) and give mission time."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Header
        from uav_tactics_control.ros_common import MISSION_START_QOS
        self._rclpy = rclpy
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node('fault_hil', context=self._context,
                                       start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self.start_s: float | None = None
        self._node.create_subscription(Header, '/mission/start', self._on_start,
                                       MISSION_START_QOS)

    def _on_start(self, msg: Any) -> None:
        if self.start_s is None:
            self.start_s = msg.stamp.sec + 1e-9 * msg.stamp.nanosec

    def wait(self, stop: threading.Event) -> bool:
        """Spin until /mission/start arrived (True) or ``stop`` is set (False)."""
        while self.start_s is None and not stop.is_set():
            self._executor.spin_once(timeout_sec=0.1)
        return self.start_s is not None

    def now_s(self) -> float:
        """Return the mission time [s] (system clock minus the start stamp)."""
        return time.time() - (self.start_s or time.time())

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self._node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self._context)


def start_gumstix_faults(drops: list[dict[str, Any]], run_dir: Path) -> threading.Event:
    """
    Start the proxies and the thread that cuts them at their faults' mission times.

    ``drops``: ``{'uav_id', 'target_port', 'start_s', 'duration_s'}`` each. Returns the event
    that stops everything (set it when the run is over); events go to ``hil_faults.json``.
    """
    stop = threading.Event()
    proxies = {d['uav_id']: CuttableProxy(proxy_port(d['uav_id']), d['target_port'])
               for d in drops}
    for p in proxies.values():
        p.start()
    log: list[dict[str, Any]] = []

    def write() -> None:
        doc = {'events': log, 'accepted': {u: p.accepted for u, p in proxies.items()}}
        (run_dir / 'hil_faults.json').write_text(json.dumps(doc, indent=1), encoding='utf-8')

    def loop() -> None:
        clock = MissionClock()
        try:
            if not clock.wait(stop):
                return
            pending = sorted(drops, key=lambda d: d['start_s'])
            while pending and not stop.is_set():
                d = pending[0]
                if clock.now_s() >= d['start_s']:
                    pending.pop(0)
                    proxies[d['uav_id']].cut(d['duration_s'])
                    log.append({'event': 'gumstix_cut', 'uav_id': d['uav_id'],
                                't_s': clock.now_s(), 'duration_s': d['duration_s']})
                    write()
                time.sleep(0.01)
            stop.wait()
        finally:
            write()
            clock.close()
            for p in proxies.values():
                p.stop()

    threading.Thread(target=loop, name='gumstix-faults', daemon=True).start()
    return stop
