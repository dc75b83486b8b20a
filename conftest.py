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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip the tests marked ``full`` unless the run is ``./scripts/test --full``."""
    if os.environ.get('UAV_TACTICS_FULL') == '1':
        return
    skip = pytest.mark.skip(reason='long tier: run ./scripts/test --full')
    for item in items:
        if 'full' in item.keywords:
            item.add_marker(skip)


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
