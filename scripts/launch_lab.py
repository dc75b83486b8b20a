#!/usr/bin/env python3
"""
Start the lab graph: one qball_driver, mpc_controller and tactic_decision per UAV.

Reads the lab's addresses from config/lab.yaml (with --hil: config/lab_hil.yaml and the
fake_motive / fake_gumstix emulators on 127.0.0.1) and publishes /mission/start once the graph
is up. Usage: scripts/launch_lab.py --scenario paper_lab [--hil] [--record DIR] [--only uav1].
"""

import sys

from uav_tactics_tools.runner import main

if __name__ == '__main__':
    sys.exit(main(sys.argv[1:], lab=True))
