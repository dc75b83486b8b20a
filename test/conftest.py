"""Workspace tests: put test/ (tools_support) and scripts/ (uav_tactics_tools) on the path."""

from pathlib import Path
import sys

for _path in (Path(__file__).resolve().parent, Path(__file__).resolve().parents[1] / 'scripts'):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))
