"""Locate the shared NatNet fixtures and this package's own fixtures for the tests."""

import os
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
LOCAL_FIXTURES = HERE / 'fixtures'


def shared_dir() -> Path | None:
    """Return the shared/ directory beside the checkout (or $UAV_TACTICS_SHARED), if present."""
    env = os.environ.get('UAV_TACTICS_SHARED')
    candidates = [Path(env)] if env else []
    candidates.append(HERE.parents[2] / '..' / 'shared')
    for candidate in candidates:
        if (candidate / 'fixtures' / 'natnet' / 'EXPECTED.json').is_file():
            return candidate.resolve()
    return None


def natnet_fixtures() -> Path:
    """Return shared/fixtures/natnet, or skip the test with the reason when it is absent."""
    shared = shared_dir()
    if shared is None:
        pytest.skip('shared NatNet fixtures not found: set UAV_TACTICS_SHARED or place shared/ '
                    'beside the checkout')
    return shared / 'fixtures' / 'natnet'
