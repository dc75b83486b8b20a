"""
Every key of config/mpc_controller*.yaml is a declared mpc_controller parameter of the right type.

A typo in a YAML key would otherwise fall back silently to the default (STYLE.md §3.1). The node is
also started with each file as ``--params-file``: rclpy then rejects a value of the wrong type (an
integer where a float is declared), which a key comparison alone would miss.
"""

from collections.abc import Iterator
from pathlib import Path

import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from uav_tactics_control.mpc_node import MpcControllerNode
import yaml

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[3]
CONFIGS = sorted((ROOT / 'config').glob('mpc_controller*.yaml'))
SCENARIO = ROOT / 'config' / 'scenarios' / 'paper_sim.yaml'
NUMERIC = (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE)


@pytest.fixture
def context() -> Iterator[Context]:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.shutdown(context=ctx)


def _node(context: Context, params_file: Path | None = None) -> MpcControllerNode:
    cli = None if params_file is None else ['--ros-args', '--params-file', str(params_file)]
    return MpcControllerNode(
        context=context, namespace='/uav1', cli_args=cli,
        parameter_overrides=[Parameter('scenario_file', value=str(SCENARIO)),
                             Parameter('uav_id', value=1)])


def _keys(path: Path) -> dict[str, object]:
    data = yaml.safe_load(path.read_text(encoding='utf-8'))
    assert list(data) == ['/**'], f'{path.name}: expected one "/**" section'
    return data['/**']['ros__parameters']


def test_both_config_files_exist() -> None:
    assert [p.name for p in CONFIGS] == ['mpc_controller.yaml', 'mpc_controller_lab.yaml']


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.name)
def test_every_yaml_key_is_a_declared_parameter(context: Context, path: Path) -> None:
    node = _node(context)
    try:
        declared = {name: p.type_ for name, p in node.get_parameters_by_prefix('').items()}
        for key, value in _keys(path).items():
            assert key in declared, f'{path.name}: {key!r} is not a declared parameter'
            kind = declared[key]
            if isinstance(value, bool):
                assert kind == Parameter.Type.BOOL, key
            elif isinstance(value, float):
                assert kind == Parameter.Type.DOUBLE, f'{path.name}: {key} must be a float'
            elif isinstance(value, int):
                assert kind == Parameter.Type.INTEGER, f'{path.name}: {key}: write {value}.0'
            elif isinstance(value, str):
                assert kind == Parameter.Type.STRING, key
            elif isinstance(value, list):
                assert kind in (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY), key
    finally:
        node.destroy_node()


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.name)
def test_node_starts_with_the_yaml_and_takes_its_values(context: Context, path: Path) -> None:
    node = _node(context, path)
    try:
        for key, value in _keys(path).items():
            got = node.get_parameter(key).value
            if isinstance(value, list):
                assert list(got) == pytest.approx(value), key
            else:
                assert got == value, key
    finally:
        node.destroy_node()


def test_every_parameter_has_a_description_and_numbers_a_range(context: Context) -> None:
    node = _node(context)
    try:
        names = sorted(n for n in node.get_parameters_by_prefix('') if n != 'use_sim_time')
        assert len(names) >= 40
        for name, descriptor in zip(names, node.describe_parameters(names)):
            assert descriptor.description, f'{name} has no description'
            if descriptor.type in NUMERIC:
                assert descriptor.floating_point_range or descriptor.integer_range, \
                    f'{name} has no range'
                assert '[' in descriptor.description, f'{name}: no unit in the description'
    finally:
        node.destroy_node()


def test_invalid_values_are_refused(context: Context) -> None:
    with pytest.raises(Exception):  # rclpy's range check (InvalidParameterValueException)
        MpcControllerNode(context=context, namespace='/uav1', parameter_overrides=[
            Parameter('scenario_file', value=str(SCENARIO)), Parameter('odom_timeout_s',
                                                                       value=-1.0)])
    with pytest.raises(ValueError, match='model must be'):
        MpcControllerNode(context=context, namespace='/uav1', parameter_overrides=[
            Parameter('scenario_file', value=str(SCENARIO)), Parameter('model', value='R3')])
    with pytest.raises(ValueError, match='scenario_file'):
        MpcControllerNode(context=context, namespace='/uav1')
