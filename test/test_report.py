"""
Tests of the report (scripts/report.py): criteria values on a synthetic bag, and failures.

The synthetic bag (uav_tactics_tools.synthetic) is ideal by construction, so the criteria have
known values; injected faults must make exactly the criteria they violate fail.
"""

import json
import math
from pathlib import Path
import subprocess
import sys

import pytest
from tools_support import ROOT, SCRIPTS

from uav_tactics_tools import synthetic  # noqa: I100 (on sys.path through test/conftest.py)
from uav_tactics_tools.reporting import make_report

PAPER_SIM = ROOT / 'config' / 'scenarios' / 'paper_sim.yaml'


@pytest.fixture(scope='module')
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp('good')
    synthetic.write_synthetic_bag(folder / 'bag', PAPER_SIM)
    return folder, make_report(folder / 'bag', folder)


def by_id(doc: dict) -> dict[str, dict]:
    return {c['id']: c for c in doc['criteria']}


def test_ideal_run_passes_every_criterion_with_the_known_values(good: tuple[Path, dict]) -> None:
    _, doc = good
    c = by_id(doc)
    assert doc['scenario'] == 'paper_sim' and doc['all_pass'] is True
    assert [k.split('.')[0] for k in c] == ['S1', 'S2', 'S3', 'S3', 'S4', 'S4', 'S5', 'S5', 'S6',
                                            'S7', 'S8', 'S8', 'SEP', 'BOX']
    assert c['S1']['value'] == pytest.approx(0.0, abs=1e-9)
    assert c['S2']['value'] == pytest.approx(0.0, abs=1e-9)
    assert c['S3.separation']['value'] == pytest.approx(0.0, abs=1e-9)
    # r - 1 = 4 exp(-tau / 8), largest at the start of the window tau = 60 s
    assert c['S4.radius']['value'] == pytest.approx(4.0 * math.exp(-7.5), rel=1e-3)
    assert c['S4.angular_speed']['value'] == pytest.approx(0.15 * math.exp(-20.0), abs=1e-6)
    assert c['S5.radius']['value'] == pytest.approx(5.0, abs=1e-6)
    assert c['S5.angular_speed']['value'] == pytest.approx(0.15, abs=1e-4)
    # cost 100 exp(-tau / 10): peak at t_s + t_sm, last sample at 240 s
    assert c['S8.rise']['value'] == pytest.approx(0.0, abs=1e-12)
    assert c['S8.end']['value'] == pytest.approx(math.exp(-(240.0 - 75.0 - 5.0) / 10.0),
                                                 rel=1e-6)
    assert c['S7']['value'] == 0.0 and c['BOX']['value'] == 0.0
    # the minimum separation, recomputed from the trajectory definition
    best = min(math.hypot(a[0] - b[0], a[1] - b[1])
               for k in range(240 * 50 + 1)
               for i, j in ((1, 2), (1, 3), (2, 3))
               for a, b in [(synthetic._state(i, k / 50, 75.0, 0.0),
                             synthetic._state(j, k / 50, 75.0, 0.0))])
    assert c['SEP']['value'] == pytest.approx(best, abs=1e-9)
    for row in doc['criteria']:
        assert set(row) >= {'id', 'description', 'value', 'op', 'bound', 'unit', 'pass'}
        assert row['op'] in ('<=', '>=', '==')
    assert doc['run']['switch_times_s']['uav1'] == pytest.approx(75.0)


def test_report_files_and_figures_are_written(good: tuple[Path, dict]) -> None:
    folder, doc = good
    assert json.loads((folder / 'criteria.json').read_text()) == json.loads(json.dumps(doc))
    md = (folder / 'report.md').read_text()
    assert '| S4.radius |' in md and 'every criterion passes' in md
    figs = sorted(p.name for p in (folder / 'figures').glob('*.png'))
    assert figs == ['fig05_trajectories.png', 'fig06_speeds.png', 'fig07_encirclement.png',
                    'fig08_cost.png', 'fig12_separation_x.png', 'fig13_separation_y.png',
                    'tactics.png']
    for name in figs:
        assert f'figures/{name}' in md
        assert (folder / 'figures' / name).stat().st_size > 10_000


def test_violations_fail_exactly_their_criteria(tmp_path: Path) -> None:
    synthetic.write_synthetic_bag(tmp_path / 'bag', PAPER_SIM, duration_s=240.0, faults={
        'uav3_y_shift_m': (50.0, 60.0, 0.1), 'nan_setpoint_at_s': 100.0})
    res = subprocess.run([sys.executable, str(SCRIPTS / 'report.py'), str(tmp_path / 'bag'),
                          '--no-figures'], capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res.stdout + res.stderr
    assert 'FAILED' in res.stdout and '| S1 |' in res.stdout
    doc = json.loads((tmp_path / 'criteria.json').read_text())
    c = by_id(doc)
    assert doc['all_pass'] is False
    assert c['S1']['value'] == pytest.approx(0.1, abs=1e-9) and c['S1']['pass'] is False
    assert c['BOX']['value'] == 1.0 and c['BOX']['pass'] is False
    failing = sorted(k for k, v in c.items() if not v['pass'])
    assert failing == ['BOX', 'S1']


def test_a_bag_without_its_scenario_is_an_error(tmp_path: Path) -> None:
    from uav_tactics_tools import bagio
    w = bagio.SplitBagWriter(tmp_path / 'bag', [('/clock', 'rosgraph_msgs/msg/Clock',
                                                 'CLOCK_QOS')], bagio.make_typestore())
    w.open()
    w.close()
    res = subprocess.run([sys.executable, str(SCRIPTS / 'report.py'), str(tmp_path / 'bag')],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and 'holds no scenario' in res.stderr
    res = subprocess.run([sys.executable, str(SCRIPTS / 'report.py'), str(tmp_path / 'bag'),
                          '--scenario', str(PAPER_SIM), '--no-figures'], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 1  # no data: every criterion fails, none passes by default
    doc = json.loads((tmp_path / 'criteria.json').read_text())
    assert not any(c['pass'] for c in doc['criteria'])
