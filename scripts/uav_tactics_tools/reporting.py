"""
Build a run's report from its bag alone: criteria.json, report.md and figures/*.png.

Pure module (no rclpy). criteria.json follows CONTRACT.md ("The main job and its outputs").
"""

import json
import math
from pathlib import Path
from typing import Any

from uav_tactics_control.scenario import load_scenario

from uav_tactics_tools.criteria import CriterionResult, evaluate
from uav_tactics_tools.rundata import load_run

__all__ = ['criteria_table', 'make_report']


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return 'n/a'
    if value == 0.0:
        return '0'
    if abs(value) >= 1000 or abs(value) < 1e-3:
        return f'{value:.3g}'
    return f'{value:.4f}'.rstrip('0').rstrip('.')


def criteria_table(results: list[CriterionResult]) -> str:
    """Return the criteria as a markdown table (what the demo prints)."""
    lines = ['| id | criterion | value | bound | unit | result |',
             '|---|---|---|---|---|---|']
    for r in results:
        desc = r.description.replace('|', '\\|')  # a |x| in a description is not a cell
        lines.append(f'| {r.criterion_id} | {desc} | {_fmt(r.value)} | '
                     f'{r.op} {_fmt(r.bound)} | {r.unit} | {"pass" if r.passed else "FAIL"} |')
    return '\n'.join(lines)


def make_report(bag_dir: Path, out_dir: Path, scenario_file: Path | None = None,
                figures: bool = True,
                exclude: tuple[float, float] | None = None) -> dict[str, Any]:
    """
    Measure the criteria of a bag and write criteria.json, report.md and figures/.

    Parameters
    ----------
    bag_dir
        The run's bag.
    out_dir
        Where to write (created if needed).
    scenario_file
        Use this scenario's criteria instead of the one stored in the bag.
    figures
        Write the figures (and link them from report.md).
    exclude
        Mission-time window [s] whose samples the criteria ignore (a respawn test's window from
        the kill to 30 s after the respawn); the figures show everything.

    Returns
    -------
    dict
        The content of criteria.json.

    """
    from uav_tactics_tools.figures import write_figures
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(scenario_file) if scenario_file is not None else None
    run = load_run(Path(bag_dir), scenario)
    results = evaluate(run.excluding(*exclude) if exclude is not None else run)
    all_pass = bool(results) and all(r.passed for r in results)
    doc = {'scenario': run.scenario.name, 'all_pass': all_pass,
           'criteria': [r.as_json() for r in results],
           'run': {'bag': str(Path(bag_dir).resolve()),
                   'git_commit': run.custom_data.get('git_commit', 'unknown'),
                   'mission_s': run.end_s,
                   'excluded_window_s': list(exclude) if exclude is not None else None,
                   'switch_times_s': {
                       f'uav{u}': run.switch_time(u) for u in run.odom},
                   'message_counts': dict(sorted(run.topic_counts.items()))}}
    tmp = out_dir / 'criteria.json.tmp'
    tmp.write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    tmp.replace(out_dir / 'criteria.json')
    paths = write_figures(run, out_dir / 'figures') if figures else []
    md = [f'# Run report: {run.scenario.name}', '',
          f'{run.scenario.description}', '',
          f'- bag: `{Path(bag_dir).resolve()}`',
          f'- git commit: `{doc["run"]["git_commit"]}`',
          f'- mission time covered: {run.end_s:.1f} s; switch times: ' + ', '.join(
              f'UAV{u} {t:.2f} s' for u, t in ((u, run.switch_time(u)) for u in run.odom)
              if t is not None) or 'none',
          f'- result: **{"every criterion passes" if all_pass else "FAILED"}**'
          + (f' (samples in [{exclude[0]:.2f}, {exclude[1]:.2f}] s excluded)' if exclude
             else ''), '',
          '## Criteria', '', criteria_table(results), '']
    notes = [f'- {r.criterion_id}: {r.note}' for r in results if r.note]
    if notes:
        md += ['Notes:', '', *notes, '']
    if paths:
        md += ['## Figures', '']
        md += [f'![{p.stem}](figures/{p.name})' + '\n' for p in paths]
    (out_dir / 'report.md').write_text('\n'.join(md) + '\n', encoding='utf-8')
    return doc
