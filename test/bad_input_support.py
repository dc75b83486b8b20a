"""
Shared pieces of the bad-input tests (issue 7 item 2): example counts, strategies, a graph.

The node tests publish generated malformed messages into one long-lived in-process graph per
test class (never a node per example) and check that the real nodes keep running, reject and
count each message by cause on /diagnostics, and keep their outputs valid. The loader tests mutate
the committed configuration files. Both draw their inputs from hypothesis with derandomized,
database-free settings, so CI runs are reproducible.
"""

from collections.abc import Callable
import math
import os
import struct
import time

from diagnostic_msgs.msg import DiagnosticArray
from hypothesis import HealthCheck, Phase, settings, strategies as st
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from uav_tactics_control.ros_common import DIAGNOSTICS_QOS

NAN = float('nan')
INF = float('inf')
NS = 1_000_000_000
INT32_MAX = 2**31 - 1
BATCH = 50  # messages per hypothesis example (one example = one batch into the live graph)


def inputs_per_kind() -> int:
    """Return the number of generated inputs per topic kind: 1,000 in CI, 10,000 with --full."""
    given = os.environ.get('UAV_TACTICS_BAD_INPUT_EXAMPLES')
    if given:
        return max(1, int(given))
    return 10_000 if os.environ.get('UAV_TACTICS_FULL') == '1' else 1_000


def batch_settings(batch: int = BATCH) -> settings:
    """
    Return hypothesis settings for batches of ``batch`` inputs (seeded, no database).

    No shrinking: replaying batches into a live graph is slow, and a failure names the message.
    """
    return settings(max_examples=max(1, math.ceil(inputs_per_kind() / batch)),
                    derandomize=True, database=None, deadline=None, print_blob=True,
                    phases=(Phase.explicit, Phase.reuse, Phase.generate),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture,
                                           HealthCheck.large_base_example])


# ------------------------------------------------------------------------------ strategies
NON_FINITE = st.sampled_from([NAN, INF, -INF, -NAN])
FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
HUGE = st.sampled_from([1e300, -1e300, 1.7976931348623157e308, -1e30, 1e30, 5e-324])
# Strings a ROS message can carry (UTF-8, no NUL): short random, odd unicode, 100 kB.
_CHARS = st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00')
ODD_UNICODE = st.sampled_from(['w\u00f6rld', 'WORLD', 'world ', ' world', 'world\u200b',
                               '\u202eworld', '\U0001f681', 'wor\u0301ld', 'world/', '/world',
                               '\ufeffworld', 'uav\u0661/base_link', '..', '\t'])
BIG_STRING = st.builds(lambda c, n: c * n, st.sampled_from(['x', '\u00e9', '\U0001f681', 'w']),
                       st.sampled_from([100_000, 25_000, 4096]))
STRINGS = st.one_of(st.text(_CHARS, max_size=40), ODD_UNICODE, BIG_STRING)


def wrong_string(*valid: str) -> st.SearchStrategy[str]:
    """Return strings that are none of ``valid`` (random, odd unicode, oversized)."""
    return STRINGS.filter(lambda s: s not in valid)


def finite_or_bad(bad_index: int, size: int) -> st.SearchStrategy[list[float]]:
    """Return ``size`` finite floats with at least the one at ``bad_index`` non-finite."""
    return st.lists(st.one_of(FINITE, NON_FINITE), min_size=size, max_size=size).map(
        lambda xs: xs[:bad_index] + [NAN if math.isfinite(xs[bad_index]) else xs[bad_index]]
        + xs[bad_index + 1:])


def non_finite_vector(size: int) -> st.SearchStrategy[list[float]]:
    """Return ``size`` floats of which at least one is NaN or infinite."""
    return st.integers(0, size - 1).flatmap(lambda i: finite_or_bad(i, size))


def junk_cdr(valid: bytes) -> st.SearchStrategy[bytes]:
    """
    Return malformed CDR derived from the serialized ``valid`` message.

    Truncations, random bytes after a valid encapsulation header, an oversized first string
    length, a wrong encapsulation kind, and random junk.
    """
    truncated = st.integers(0, max(len(valid) - 1, 0)).map(lambda n: valid[:n])
    random_body = st.binary(min_size=0, max_size=600).map(lambda b: b'\x00\x01\x00\x00' + b)
    huge_length = st.integers(len(valid), 2**32 - 1).map(
        lambda n: valid[:12] + struct.pack('<I', n) + valid[16:])
    bad_kind = st.integers(2, 255).map(lambda k: valid[:1] + bytes([k]) + valid[2:])
    junk = st.binary(min_size=0, max_size=64)
    return st.one_of(truncated, random_body, huge_length, bad_kind, junk)


def now_ns() -> int:
    """Return the system time [ns] (the ROS clock of a node without sim time)."""
    return time.time_ns()


def future_stamp_ns(min_ahead_s: float) -> st.SearchStrategy[Callable[[], int]]:
    """
    Return stamps at least ``min_ahead_s`` ahead of now, up to the int32 seconds limit.

    The stamps are callables evaluated when the message is built (a batch is drawn before it is
    published, and publishing it takes seconds on a loaded machine).
    """
    return st.one_of(
        st.floats(min_ahead_s, 1e4).map(lambda s: lambda: now_ns() + int(s * NS)),
        st.just(lambda: INT32_MAX * NS + NS - 1))


def old_stamp_ns(min_behind_s: float) -> st.SearchStrategy[Callable[[], int]]:
    """Return stamps at least ``min_behind_s`` behind now, down to 0 and negative seconds."""
    return st.one_of(
        st.floats(min_behind_s, 1e6).map(lambda s: lambda: now_ns() - int(s * NS)),
        st.sampled_from([0, 1, -NS, -(2**31) * NS]).map(lambda t: lambda: t))


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """Return (sec, nanosec) of a stamp [ns] for a builtin_interfaces/Time."""
    sec, nanosec = divmod(int(stamp_ns), NS)
    return max(-(2**31), min(sec, INT32_MAX)), nanosec


# ------------------------------------------------------------------------------ the graph
class Graph:
    """
    An in-process graph with a private Context: the nodes under test and a harness node.

    One executor spins everything in the test thread; the harness node reads /diagnostics.
    """

    def __init__(self, context: Context) -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes: list[Node] = []
        self.harness = Node('bad_input_harness', context=context)
        self.add(self.harness)
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.harness.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                         DIAGNOSTICS_QOS)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

    def add(self, *nodes: Node) -> None:
        for node in nodes:
            self.nodes.append(node)
            self.executor.add_node(node)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float,
                   step_s: float = 0.01) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=step_s)
        return condition()

    def spin_for(self, duration_s: float) -> None:
        self.spin_until(lambda: False, duration_s)

    def published_counters(self, node_name: str, timeout_s: float = 5.0) -> dict[str, str]:
        """Return the newest /diagnostics counters of ``node_name`` received after this call."""
        self.diagnostics.pop(node_name, None)
        assert self.spin_until(lambda: node_name in self.diagnostics, timeout_s), (
            f'no /diagnostics from {node_name} within {timeout_s} s')
        return self.diagnostics[node_name]

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown(timeout_sec=1.0)


def in_box(point: tuple[float, float, float],
           box: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]) -> bool:
    """Return True when ``point`` is finite and inside ``box`` ((lo, hi) per axis)."""
    return all(math.isfinite(v) and lo <= v <= hi for v, (lo, hi) in zip(point, box))


def nan_or_finite(value: float) -> bool:
    """Return True for NaN (CONTRACT: unknown) or a finite value, False for +-inf."""
    return math.isnan(value) or math.isfinite(value)
