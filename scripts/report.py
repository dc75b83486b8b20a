#!/usr/bin/env python3
"""
Build a run's report from its bag alone: criteria.json, report.md and figures/*.png.

Usage: scripts/report.py BAG [--out DIR] [--scenario FILE] [--no-figures]. The output folder
defaults to the bag's parent folder (runs/<run>/). Prints the criteria table; exits 0 only when
every criterion passes (1 when one fails, 2 when the bag cannot be read).
"""

import argparse
from pathlib import Path
import sys

from uav_tactics_tools.reporting import criteria_table, make_report


def main(argv: list[str] | None = None) -> int:
    """Write the report of one bag; return the exit status."""
    p = argparse.ArgumentParser(prog='report.py', description=__doc__.splitlines()[1])
    p.add_argument('bag', type=Path, help='the rosbag2 bag folder of the run')
    p.add_argument('--out', type=Path, default=None,
                   help="output folder (default: the bag's parent)")
    p.add_argument('--scenario', type=Path, default=None,
                   help="measure this scenario's criteria instead of the bag's own")
    p.add_argument('--no-figures', action='store_true', help='skip the figures')
    p.add_argument('--exclude', type=float, nargs=2, default=None, metavar=('FROM_S', 'TO_S'),
                   help='ignore the samples of this mission-time window in the criteria')
    args = p.parse_args(argv)
    out = args.out or args.bag.resolve().parent
    try:
        doc = make_report(args.bag, out, args.scenario, figures=not args.no_figures,
                          exclude=tuple(args.exclude) if args.exclude else None)
    except (OSError, ValueError, KeyError) as exc:
        print(f'report: error: {args.bag}: {exc}', file=sys.stderr)
        return 2
    from uav_tactics_tools.criteria import CriterionResult
    rows = [CriterionResult(c['id'], c['description'],
                            c['value'] if c['value'] is not None else float('nan'),
                            c['op'], c['bound'], c['unit'], c['pass']) for c in doc['criteria']]
    print(f'scenario {doc["scenario"]}: criteria of {args.bag}')
    print(criteria_table(rows))
    print(f'report: {"every criterion passes" if doc["all_pass"] else "FAILED"}; wrote '
          f'{out / "criteria.json"}, {out / "report.md"}, {out / "figures"}/')
    return 0 if doc['all_pass'] else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
