"""Every scenario file loads, its criteria are measurable, and bad files are rejected by name."""

from pathlib import Path

import pytest
from tools_support import ROOT
import yaml

from uav_tactics_control.scenario import load_scenario, ScenarioError  # noqa: I100
from uav_tactics_tools.criteria import KINDS

SCENARIOS = sorted((ROOT / 'config' / 'scenarios').glob('*.yaml'))
NAMES = ['high_threat', 'moving_target', 'paper_lab', 'paper_sim', 'ring', 'swarm10']


def test_every_scenario_of_issue_6_exists() -> None:
    stems = [p.stem for p in SCENARIOS]
    assert sorted(set(NAMES) - set(stems)) == [], 'a scenario of issue 6 is missing'
    # Every other scenario file is a fault scenario of the reliability campaign.
    assert all(s.startswith('fault_') for s in set(stems) - set(NAMES)), stems


@pytest.mark.parametrize('path', SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_scenario_loads_and_its_criteria_are_measurable(path: Path) -> None:
    s = load_scenario(path)
    assert s.name == path.stem
    assert s.criteria, 'a scenario without criteria cannot pass or fail'
    ids = set(s.uav_ids)
    for c in s.criteria:
        assert str(c.param('kind', c.criterion_id)) in KINDS, c.criterion_id
        for key in ('encirclers', 'formation', 'uavs'):
            assert set(c.param(key) or []) <= ids, (c.criterion_id, key)
        for pair in c.param('pairs') or []:
            assert set(pair) <= ids
    for u in s.uavs:
        assert s.arena.contains(*u.initial_m, s.altitude_m)
    ids = [c.criterion_id for c in s.criteria]
    assert 'BOX' in ids and len(ids) == len(set(ids))


def test_paper_values_of_spec_7_and_9() -> None:
    sim = load_scenario(ROOT / 'config' / 'scenarios' / 'paper_sim.yaml')
    lab = load_scenario(ROOT / 'config' / 'scenarios' / 'paper_lab.yaml')
    assert [u.initial_m for u in lab.uavs] == [(0.0, 1.0), (1.7, 1.0), (-1.7, 1.0)]
    assert lab.target(1).appear_s == 50.0 and lab.decision.sensing_radius_m == 3.0
    assert lab.arena.x_m == (-2.5, 2.5) and lab.arena.y_m == (-1.5, 1.5)
    assert [u.clear_point_m for u in lab.uavs] == [None, (2.1, 1.2), (-2.1, 1.2)]
    ring = load_scenario(ROOT / 'config' / 'scenarios' / 'ring.yaml')
    assert ring.target(1).max_encirclers == 3 and ring.uavs == sim.uavs
    assert (ring.target(1).threat, ring.target(1).importance) == (0.1, 0.95)
    high = load_scenario(ROOT / 'config' / 'scenarios' / 'high_threat.yaml')
    assert (high.target(1).threat, high.target(1).importance) == (0.9, 0.5)
    moving = load_scenario(ROOT / 'config' / 'scenarios' / 'moving_target.yaml')
    assert moving.target(1).velocity_mps == (0.0, -0.05)
    swarm = load_scenario(ROOT / 'config' / 'scenarios' / 'swarm10.yaml')
    assert swarm.uav_ids == tuple(range(1, 11))
    slots = [u.slot_m for u in swarm.uavs]
    assert all(abs((a[1] - b[1]) - 1.7) < 1e-9 for a, b in zip(slots, slots[1:]))


@pytest.mark.parametrize('edit, key', [
    (lambda d: d['timing'].update(mpc_dt_ss=0.5), "'timing.mpc_dt_ss'"),
    (lambda d: d['uavs'][1].update(initial_m=[0.0]), "'uavs[1].initial_m'"),
    (lambda d: d['targets'][0].update(threat=1.5), "'targets[0].threat'"),
    (lambda d: d['criteria'][0].update(param={}), "'criteria[0].param'"),
    (lambda d: d.pop('arena'), "'arena'"),
])
def test_a_bad_scenario_file_is_rejected_naming_the_file_and_the_key(
        tmp_path: Path, edit, key: str) -> None:
    data = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'paper_sim.yaml').read_text())
    edit(data)
    bad = tmp_path / 'bad_scenario.yaml'
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert str(bad) in str(info.value) and key in str(info.value)


@pytest.mark.parametrize('uav_ids', ['«7', [1.5], [True], [0], {'a': 1}])
def test_fault_uav_ids_must_be_a_list_of_uav_ids(tmp_path: Path, uav_ids: object) -> None:
    # found by the loader fuzzing: a string became int() of its characters (ValueError)
    data = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'fault_mocap_all_2s.yaml').read_text())
    data['faults'][0]['uav_ids'] = uav_ids
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding='utf-8')
    with pytest.raises(ScenarioError, match=r'faults\[0\]\.uav_ids') as info:
        load_scenario(path)
    assert str(path) in str(info.value)
