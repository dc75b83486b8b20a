"""
Start and stop the ``fake_motive`` / ``fake_gumstix`` emulators as subprocesses (for tests).

Each emulator runs as ``python -m qball_driver.<name>`` in its own process group and prints
JSON event lines; :class:`EmulatorProcess` collects them in a background thread, waits for the
``ready`` event, and stops the group with SIGINT, then SIGTERM, then SIGKILL. No rclpy.
"""

import json
import os
from pathlib import Path
import queue
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Sequence

_PACKAGE_ROOTS = (Path(__file__).resolve().parents[1],
                  Path(__file__).resolve().parents[2] / 'uav_tactics_control')


class EmulatorProcess:
    """
    One emulator subprocess and its JSON events.

    Example::

        with EmulatorProcess('fake_motive', ['--command-port', '0']) as motive:
            port = motive.ready['command_port']

    """

    def __init__(self, name: str, args: Sequence[str], *, ready_timeout_s: float = 20.0,
                 cwd: str | Path | None = None) -> None:
        if name not in ('fake_motive', 'fake_gumstix'):
            raise ValueError(f'unknown emulator {name!r}')
        self.name = name
        self._args = [sys.executable, '-u', '-m', f'qball_driver.{name}', *args]
        self._ready_timeout_s = ready_timeout_s
        self._cwd = cwd
        self._events: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._queue: queue.Queue[dict[str, Any]] = queue.Queue()
        self._process: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self.ready: dict[str, Any] = {}
        self.stderr = ''

    def start(self) -> 'EmulatorProcess':
        """Start the process and wait for its ``ready`` event."""
        env = dict(os.environ)
        extra = [str(p) for p in _PACKAGE_ROOTS if p.is_dir()]
        env['PYTHONPATH'] = os.pathsep.join(extra + [env['PYTHONPATH']] if env.get(
            'PYTHONPATH') else extra)
        self._process = subprocess.Popen(self._args, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, env=env,
                                         cwd=self._cwd, start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        event = self.wait_event(lambda e: e.get('event') == 'ready', self._ready_timeout_s)
        if event is None:
            self.stop()
            raise RuntimeError(f'{self.name} did not become ready: {self.stderr[-2000:]}')
        self.ready = event
        return self

    def _read(self) -> None:
        if self._process is None or self._process.stdout is None:
            return
        for line in self._process.stdout:
            try:
                event = json.loads(line)
            except ValueError:
                event = {'event': 'text', 'text': line.rstrip('\n')}
            with self._lock:
                self._events.append(event)
            self._queue.put(event)

    @property
    def events(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self._events)

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def alive(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def wait_event(self, predicate: Callable[[dict[str, Any]], bool],
                   timeout_s: float) -> dict[str, Any] | None:
        """Return the first event (past or future) matching predicate, or None at the timeout."""
        for event in self.events:
            if predicate(event):
                return event
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return None
            try:
                event = self._queue.get(timeout=min(remaining, 0.1))
            except queue.Empty:
                if not self.alive() and self._queue.empty():
                    return None
                continue
            if predicate(event):
                return event

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Stop the process group (SIGINT, SIGTERM, SIGKILL); return the exit code."""
        process = self._process
        if process is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if process.poll() is not None:
                break
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                break
            try:
                process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                continue
        code = process.wait()
        if process.stderr is not None:
            self.stderr = process.stderr.read()
            process.stderr.close()
        if self._reader is not None:
            self._reader.join(2.0)
        if process.stdout is not None:
            process.stdout.close()
        return code

    def kill(self) -> None:
        """Kill the process group at once (a crash, for reconnection tests)."""
        if self._process is not None and self._process.poll() is None:
            os.killpg(self._process.pid, signal.SIGKILL)
        self.stop()

    def __enter__(self) -> 'EmulatorProcess':
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
