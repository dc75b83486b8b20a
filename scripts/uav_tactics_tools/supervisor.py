"""
Start, watch, respawn and stop the processes of a run (no rclpy).

Each child runs in its own session (its own process group) with a parent-death signal
(``prctl(PR_SET_PDEATHSIG, SIGKILL)`` set between fork and exec), so it dies with the launcher
even when the launcher is killed with SIGKILL. Its stdout and stderr are merged, written to
``<run>/logs/<node>.log`` and echoed with the node's name as prefix. Stopping follows ros2/launch:
SIGINT to every group, SIGTERM to what is left after a grace period, SIGKILL after another; a
child that needed SIGKILL did not shut down cleanly.
"""

import ctypes
import dataclasses
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Callable, IO, Iterable, Sequence

__all__ = ['Child', 'Supervisor', 'pid_alive']

PR_SET_PDEATHSIG = 1


def _child_setup(parent_pid: int) -> Callable[[], None]:
    """Return the preexec function: die with the parent (SIGKILL), and not be born an orphan."""
    def setup() -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        # The parent may have died between fork and prctl: then nobody would ever signal us.
        if os.getppid() != parent_pid:
            os._exit(70)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return setup


def pid_alive(pid: int) -> bool:
    """Return True when ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] not in ('Z', 'X')


@dataclasses.dataclass
class Child:
    """One supervised process (across its respawns)."""

    key: str
    cmd: list[str]
    respawn: bool = False
    proc: subprocess.Popen | None = None
    pids: list[int] = dataclasses.field(default_factory=list)
    restarts: int = 0
    exit_codes: list[int] = dataclasses.field(default_factory=list)
    stop_signal: str = ''
    started_wall_s: float = 0.0
    pump: threading.Thread | None = None

    @property
    def pid(self) -> int:
        """Return the pid of the current process (0 before the first start)."""
        return self.proc.pid if self.proc is not None else 0

    def running(self) -> bool:
        """Return True while the current process has not exited."""
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    """
    Run a set of child processes of one launcher.

    Parameters
    ----------
    env
        Environment of every child.
    log_dir
        Folder of the per-node log files.
    out
        Where prefixed log lines go (the launcher's stdout).
    state_file
        JSON file rewritten after every start, respawn and exit (pids, restarts, exit codes).

    """

    def __init__(self, env: dict[str, str], log_dir: Path, out: IO[str] | None = None,
                 state_file: Path | None = None, quiet: bool = False) -> None:
        self._env = dict(env)
        self._env.setdefault('PYTHONUNBUFFERED', '1')
        self._env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
        self._log_dir = log_dir
        self._out = out or sys.stdout
        self._quiet = quiet
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._state_file = state_file
        self.children: dict[str, Child] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    # ---- output ---------------------------------------------------------------------------------

    def say(self, text: str) -> None:
        """Write one line of the launcher itself."""
        with self._lock:
            self._out.write(f'[launcher] {time.monotonic() - self._t0:7.2f} s: {text}\n')
            self._out.flush()

    def _pump(self, child: Child, stream: IO[bytes], log: IO[bytes]) -> None:
        prefix = f'[{child.key}] '
        try:
            for raw in iter(stream.readline, b''):
                log.write(raw)
                log.flush()
                if not self._quiet:
                    line = raw.decode('utf-8', 'replace').rstrip('\n')
                    with self._lock:
                        self._out.write(prefix + line + '\n')
                        self._out.flush()
        finally:
            stream.close()
            log.close()

    # ---- processes ------------------------------------------------------------------------------

    def start(self, key: str, cmd: Sequence[str], respawn: bool = False) -> Child:
        """Start the child ``key`` (call from the main thread: PDEATHSIG follows the thread)."""
        child = self.children.get(key) or Child(key=key, cmd=list(cmd), respawn=respawn)
        self.children[key] = child
        self._spawn(child)
        return child

    def _spawn(self, child: Child) -> None:
        safe = child.key.replace('/', '_')
        log = (self._log_dir / f'{safe}.log').open('ab')
        child.proc = subprocess.Popen(
            child.cmd, env=self._env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, start_new_session=True,
            preexec_fn=_child_setup(os.getpid()))  # noqa: PLW1509 (needed for PDEATHSIG)
        child.pids.append(child.proc.pid)
        child.started_wall_s = time.monotonic()
        assert child.proc.stdout is not None  # noqa: S101 (stdout=PIPE above)
        child.pump = threading.Thread(target=self._pump, args=(child, child.proc.stdout, log),
                                      name=f'log-{safe}', daemon=True)
        child.pump.start()
        self.say(f'started {child.key} (pid {child.proc.pid})')
        self._write_state()

    def respawn(self, child: Child) -> None:
        """Start ``child`` again after it exited."""
        child.restarts += 1
        self._spawn(child)

    def poll(self) -> list[tuple[Child, int]]:
        """Return the children that exited since the last call, with their exit codes."""
        exited = []
        for child in self.children.values():
            if child.proc is not None and len(child.exit_codes) < len(child.pids):
                code = child.proc.poll()
                if code is not None:
                    child.exit_codes.append(code)
                    exited.append((child, code))
        if exited:
            self._write_state()
        return exited

    def kill(self, key: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to the process group of child ``key`` (fault injection)."""
        child = self.children[key]
        if child.running():
            os.killpg(child.pid, sig)

    def _signal_all(self, sig: int, name: str, keys: Iterable[str] | None = None) -> None:
        for child in self.children.values():
            if (keys is None or child.key in keys) and child.running():
                child.stop_signal = name
                try:
                    os.killpg(child.pid, sig)
                except ProcessLookupError:
                    pass

    def _wait_all(self, timeout_s: float, keys: Iterable[str] | None = None) -> bool:
        deadline = time.monotonic() + timeout_s
        for child in self.children.values():
            if child.proc is None or (keys is not None and child.key not in keys):
                continue
            left = max(0.0, deadline - time.monotonic())
            try:
                child.proc.wait(timeout=left)
            except subprocess.TimeoutExpired:
                return False
        return True

    def stop_all(self, grace_s: float = 5.0, last: Iterable[str] = ()) -> list[str]:
        """
        Stop every child: SIGINT, then SIGTERM after ``grace_s``, then SIGKILL after ``grace_s``.

        The children named in ``last`` get their SIGINT once the others exited (or ``grace_s``
        passed).

        Returns
        -------
        list of str
            The keys of the children that needed SIGKILL (each one a failure).

        """
        last = set(last)
        if not any(c.running() for c in self.children.values()):
            self.poll()
            return []
        self.say('stopping every node (SIGINT)')
        first = [k for k in self.children if k not in last]
        if len(first) < len(self.children):
            # the recorder last: it drains what the others sent while they shut down
            self._signal_all(signal.SIGINT, 'SIGINT', first)
            self._wait_all(grace_s, first)
        self._signal_all(signal.SIGINT, 'SIGINT')
        if not self._wait_all(grace_s):
            left = [c.key for c in self.children.values() if c.running()]
            self.say(f'still running after {grace_s:g} s: {", ".join(left)}: SIGTERM')
            self._signal_all(signal.SIGTERM, 'SIGTERM')
            if not self._wait_all(grace_s):
                left = [c.key for c in self.children.values() if c.running()]
                self.say(f'still running after another {grace_s:g} s: {", ".join(left)}: '
                         'SIGKILL (a failure)')
                self._signal_all(signal.SIGKILL, 'SIGKILL')
                self._wait_all(grace_s)
        for child in self.children.values():
            if child.pump is not None:
                child.pump.join(timeout=2.0)
        self.poll()
        return [c.key for c in self.children.values() if c.stop_signal == 'SIGKILL']

    def _write_state(self) -> None:
        if self._state_file is None:
            return
        state = {c.key: {'pids': c.pids, 'pid': c.pid, 'restarts': c.restarts,
                         'exit_codes': c.exit_codes, 'running': c.running(), 'cmd': c.cmd}
                 for c in self.children.values()}
        tmp = self._state_file.with_name(self._state_file.name + '.tmp')
        tmp.write_text(json.dumps(state, indent=1), encoding='utf-8')
        os.replace(tmp, self._state_file)
