"""Target packet authentication in the launchers' plans (issue 7 item 3): on in the lab."""

import os
from pathlib import Path

import pytest
from tools_support import ROOT
import yaml

from uav_tactics_decision.auth import load_keys, make_key_file  # noqa: I100
from uav_tactics_tools import launcher  # noqa: I100 (on sys.path through tools_support)


def _lab_file(tmp_path: Path) -> Path:
    lab = tmp_path / 'lab.yaml'
    lab.write_text(yaml.safe_dump({
        'format_version': 1, 'qball_driver': {'natnet_server_address': '127.0.0.1'},
        'uavs': [{'id': i, 'rigid_body_id': i, 'gumstix_uri': f'tcpip://127.0.0.1:1800{i}',
                  'gumstix_role': 'client'} for i in (1, 2, 3)],
        'target_rigid_body_ids': [10]}))
    return lab


def _decision_params(plan: launcher.RunPlan) -> list[tuple[bool, str]]:
    return [(n.param('require_authentication'), n.param('packet_keys_file'))
            for n in plan.nodes if n.name == 'tactic_decision']


def test_hil_run_gets_a_fresh_owner_only_key_file(tmp_path: Path) -> None:
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_lab', run_dir=tmp_path / 'r', lab=True, hil=True,
        lab_config=_lab_file(tmp_path)), ROOT)
    keys = tmp_path / 'r' / 'keys.yaml'
    assert _decision_params(plan) == [(True, str(keys))] * 3
    assert os.stat(keys).st_mode & 0o777 == 0o600
    ring = load_keys(keys)
    assert sorted(ring.keys) == ['uav1', 'uav2', 'uav3']
    text = plan.params_file.read_text()
    written = yaml.safe_load(text)
    assert written['/uav2/tactic_decision']['ros__parameters']['require_authentication'] is True
    assert not any(secret.hex() in text for secret in ring.keys.values())  # path, no secrets


def test_sim_is_unauthenticated_unless_asked(tmp_path: Path) -> None:
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_sim', run_dir=tmp_path / 'a'), ROOT)
    assert _decision_params(plan) == [(False, '')] * 3
    assert not (tmp_path / 'a' / 'keys.yaml').exists()
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_sim', run_dir=tmp_path / 'b', authenticate=True), ROOT)
    assert _decision_params(plan) == [(True, str(tmp_path / 'b' / 'keys.yaml'))] * 3


def test_real_lab_needs_its_key_file(tmp_path: Path) -> None:
    lab = _lab_file(tmp_path)
    missing = tmp_path / 'nokeys.yaml'
    with pytest.raises(launcher.LaunchError, match='make_keys.py'):
        launcher.prepare_run(launcher.LaunchOptions(
            scenario='paper_lab', run_dir=tmp_path / 'r', lab=True, lab_config=lab,
            keys_file=missing), ROOT)
    keys = tmp_path / 'lab_keys.yaml'
    make_key_file(keys, [1, 2, 3])
    os.chmod(keys, 0o640)
    with pytest.raises(launcher.LaunchError, match='owner only'):
        launcher.prepare_run(launcher.LaunchOptions(
            scenario='paper_lab', run_dir=tmp_path / 'r', lab=True, lab_config=lab,
            keys_file=keys), ROOT)
    os.chmod(keys, 0o600)
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_lab', run_dir=tmp_path / 'r', lab=True, lab_config=lab,
        keys_file=keys), ROOT)
    assert _decision_params(plan) == [(True, str(keys))] * 3
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_lab', run_dir=tmp_path / 's', lab=True, lab_config=lab,
        authenticate=False), ROOT)
    assert _decision_params(plan) == [(False, '')] * 3
