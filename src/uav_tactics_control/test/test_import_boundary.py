"""
The core modules of the three Python packages import neither rclpy nor any message package.

Two layers per package (STYLE.md §3.0 rule 1, COMMON.md): ROS glue lives in ``*_node.py``,
``conversions.py``, ``ros_common.py`` and the executables' main modules (the ``console_scripts``
entry points of each ``setup.py``); everything else is core and must run without ROS. Imports
are found by parsing each module with :mod:`ast` (also those inside functions), never by
importing it.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
PACKAGES = ('uav_tactics_control', 'uav_tactics_decision', 'qball_driver')
GLUE_NAMES = ('conversions.py', 'ros_common.py')
# Top-level modules of ROS: the client library, generated interfaces (*_msgs, *_srvs,
# *_interfaces) and the rosidl runtime.
ROS_MODULES = ('rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'rpyutils')
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')


def _entry_point_modules(package: str) -> set[str]:
    """Return the file names of the modules named by the console_scripts of ``setup.py``."""
    tree = ast.parse((ROOT / 'src' / package / 'setup.py').read_text(encoding='utf-8'))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and '=' in node.value:
            target = node.value.split('=', 1)[1].strip()
            module = target.split(':', 1)[0].strip()
            if module.startswith(package + '.'):
                names.add(module.split('.')[-1] + '.py')
    return names


def _core_modules() -> list[Path]:
    modules = []
    for package in PACKAGES:
        glue = _entry_point_modules(package) | set(GLUE_NAMES)
        for path in sorted((ROOT / 'src' / package / package).rglob('*.py')):
            if path.name.endswith('_node.py') or path.name in glue:
                continue
            modules.append(path)
    return modules


def _ros_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            top = name.split('.')[0]
            if top in ROS_MODULES or top.endswith(ROS_SUFFIXES):
                found.append(f'line {node.lineno}: {name}')
    return found


def test_the_glue_list_comes_from_the_packages() -> None:
    assert 'mpc_node.py' in _entry_point_modules('uav_tactics_control')
    assert len(_core_modules()) >= 10  # the check would be vacuous without modules


def test_the_checker_finds_ros_imports(tmp_path: Path) -> None:
    sample = tmp_path / 'sample.py'
    sample.write_text('import os\nfrom nav_msgs.msg import Odometry\n\n\ndef f():\n'
                      '    import rclpy.node\n    from std_srvs.srv import Trigger\n',
                      encoding='utf-8')
    assert _ros_imports(sample) == ['line 2: nav_msgs.msg', 'line 6: rclpy.node',
                                    'line 7: std_srvs.srv']


@pytest.mark.parametrize('path', _core_modules(),
                         ids=lambda p: str(p.relative_to(ROOT / 'src')))
def test_core_module_imports_no_ros(path: Path) -> None:
    assert _ros_imports(path) == [], f'{path.relative_to(ROOT)} imports ROS (a core module)'
