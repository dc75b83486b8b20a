#!/usr/bin/env python3
"""
Start every node of a simulation scenario, each as its own process (no `launch` package here).

Usage: scripts/launch_sim.py --scenario paper_sim [--uavs N] [--duration S] [--speed X]
[--record DIR] [--only uav2,uav3] [--run-dir DIR] [--dry-run]. See --help and README.
"""

import sys

from uav_tactics_tools.runner import main

if __name__ == '__main__':
    sys.exit(main(sys.argv[1:], lab=False))
