"""Repository-wide pytest configuration: network defaults, the --full tier, shared fixtures."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent

# Network hygiene for every test, also when pytest is started without scripts/test: DDS discovery
# stays on this host and the session gets its own domain (a value the user exported wins).
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 101 + 1))
os.environ.setdefault('UAV_TACTICS_ROOT', str(ROOT))


# Tests of whole process graphs over DDS whose pass bounds include timing on the ROS clock (a
# failsafe within one 20 ms tick, a respawn before a wall-time wait runs out). On 2 shared cores a
# load spike can make one of them miss; such a test is run again, at most twice, and every rerun is
# reported in the summary (pytest-rerunfailures prints R and "rerun"). Pure tests never rerun.
_GRAPH_TEST_FILES = ('test_faults.py', 'test_missions.py', 'test_launcher.py', 'test_recorder.py',
                     'test_driver_e2e.py', 'test_mpc_node.py', 'test_decision_node.py',
                     'test_decision_auth.py', 'test_sim_node.py', 'test_bad_input_nodes.py',
                     'test_natnet_client.py', 'test_fakes.py', 'test_gumstix.py',
                     'test_durability.py', 'test_compose.py')


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip ``full`` tests unless --full, ``slow`` ones unless UAV_TACTICS_SLOW=1; graph reruns."""
    full = os.environ.get('UAV_TACTICS_FULL') == '1'
    slow = os.environ.get('UAV_TACTICS_SLOW') == '1'
    skip = pytest.mark.skip(reason='long tier: run ./scripts/test --full')
    skip_slow = pytest.mark.skip(reason='the soak: run with UAV_TACTICS_SLOW=1 (README)')
    for item in items:
        if 'slow' in item.keywords and not slow:
            item.add_marker(skip_slow)
        elif 'full' in item.keywords and not full:
            item.add_marker(skip)
        elif item.path.name in _GRAPH_TEST_FILES:
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=2))


@pytest.fixture
def repo_root() -> Path:
    """Return the repository root."""
    return ROOT


@pytest.fixture
def shared_dir() -> Path:
    """Return ../shared beside the checkout (CONTRACT, SPEC, NatNet fixtures); skip if absent."""
    env = os.environ.get('UAV_TACTICS_SHARED')
    path = Path(env) if env else ROOT.parent / 'shared'
    if not path.is_dir():
        pytest.skip(f'the shared folder is not beside the checkout: {path}')
    return path
