"""
Bad input, everywhere (issue 7 item 2): every configuration loader given broken files.

Random mutations of the committed files (a deleted key, a value of the wrong type, NaN or
infinity, an unknown key, truncated YAML, binary junk) must give either a valid configuration or
ONE error of the loader's own ValueError subclass whose message names the file and the key; never
another exception. Then every node executable given a bad scenario, rule base or parameter file
exits non-zero with a clear message naming the file (nothing starts half-configured).
Mutated files per loader: 200 (CI), 2,000 with ./scripts/test --full (bad_input_support).
"""

from collections.abc import Callable
import copy
import math
import os
from pathlib import Path
import subprocess

from bad_input_support import batch_settings
from hypothesis import given, strategies as st
import numpy as np
import pytest
from uav_tactics_control.model import ModelError, PlantModel
from uav_tactics_control.scenario import load_scenario, ScenarioError
from uav_tactics_decision.auth import AuthError, load_keys, make_key_file
from uav_tactics_decision.fuzzy import RULE_LABELS
from uav_tactics_decision.rulebase import load_rulebase, RuleBase, RuleBaseError, save_rulebase
from uav_tactics_tools.launcher import LaunchError, load_lab_config
import yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / 'config' / 'scenarios').glob('*.yaml'))
# Loading a file costs milliseconds (pure-Python YAML in the loaders): one mutated file per
# example, 200 per loader in CI, 2,000 with --full.
SETTINGS = batch_settings(batch=5)
UNKNOWN = 'zz_unknown_key'
_PATHS: dict[str, list[tuple]] = {}  # the node paths of each source text (computed once)


def _rulebase_file(folder: Path) -> Path:
    committed = ROOT / 'config' / 'rulebase.yaml'
    if committed.is_file():
        return committed
    q = np.zeros((len(RULE_LABELS), 2))
    q[::3, 1] = 1.0
    path = folder / 'rulebase_source.yaml'
    save_rulebase(RuleBase.from_q_table(q, seed=1, training_scenario={'test': True}), path)
    return path


def _load_models(path: Path) -> None:
    for name in ('R1', 'literal', 'R2'):
        PlantModel.from_config(name, path)


def _load_keys(path: Path) -> None:
    os.chmod(path, 0o600)
    load_keys(path)


# name: (error class, loader(path), source files(folder))
LOADERS: dict[str, tuple[type[Exception], Callable[[Path], object],
                         Callable[[Path], list[Path]]]] = {
    'scenario': (ScenarioError, load_scenario, lambda folder: SCENARIOS),
    'rulebase': (RuleBaseError, load_rulebase, lambda folder: [_rulebase_file(folder)]),
    'keys': (AuthError, _load_keys,
             lambda folder: [make_key_file(folder / 'keys_source.yaml', [1, 2, 3]) and
                             folder / 'keys_source.yaml']),
    'models': (ModelError, _load_models, lambda folder: [ROOT / 'config' / 'models.yaml']),
    'lab': (LaunchError, lambda path: load_lab_config(path, (1, 2, 3)),
            lambda folder: [ROOT / 'config' / 'lab.yaml', ROOT / 'config' / 'lab_hil.yaml']),
}


def _paths(tree: object, prefix: tuple = ()) -> list[tuple]:
    """Return the path (keys and indices) of every node of a YAML tree."""
    out = [prefix]
    if isinstance(tree, dict):
        for k, v in tree.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out += _paths(v, prefix + (i,))
    return out


def _get(tree: object, path: tuple) -> object:
    for part in path:
        tree = tree[part]  # type: ignore[index]
    return tree


JUNK_VALUES = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, None, True, False, '', 'x', [], {}, [1, 2],
                     {'a': 1}, -1, 0, 2**70, -1e308, 1e-320, '\u00e9\U0001f681', 'nan', '1.0']),
    st.text(max_size=20), st.integers(), st.floats())


@st.composite
def mutated(draw: st.DrawFn, tree: object, text: str) -> tuple[str, bytes, tuple]:
    """Return (operation, file bytes, path of the mutated key) of one mutation."""
    op = draw(st.sampled_from(['delete', 'replace', 'unknown', 'truncate', 'junk']))
    if op == 'truncate':
        cut = draw(st.integers(0, max(len(text) - 1, 0)))
        return op, text[:cut].encode('utf-8'), ()
    if op == 'junk':
        data = text.encode('utf-8')
        at = draw(st.integers(0, len(data)))
        junk = draw(st.binary(min_size=1, max_size=64))
        return op, draw(st.sampled_from([data[:at] + junk + data[at:], junk])), ()
    # Keyed by the text, not id(tree): a tree of an earlier test can be freed and its id
    # reused by another loader's tree, whose key paths would then be wrong.
    paths = _PATHS.setdefault(text, [p for p in _paths(tree) if p])
    data = copy.deepcopy(tree)
    if op == 'unknown':
        dicts = [()] + [p for p in paths if isinstance(_get(data, p), dict)]
        path = draw(st.sampled_from(dicts))
        _get(data, path)[UNKNOWN] = draw(JUNK_VALUES)  # type: ignore[index]
        path = path + (UNKNOWN,)
    else:
        path = draw(st.sampled_from(paths))
        parent = _get(data, path[:-1])
        if op == 'delete':
            del parent[path[-1]]  # type: ignore[attr-defined]
        else:
            parent[path[-1]] = draw(JUNK_VALUES)  # type: ignore[index]
    dumper = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
    return op, yaml.dump(data, Dumper=dumper, allow_unicode=True).encode('utf-8'), path


def check_one_clear_error(error_class: type[Exception], load: Callable[[Path], object],
                          path: Path, op: str, key_path: tuple) -> None:
    """Load ``path``: success, or one ``error_class`` naming the file (and the key)."""
    try:
        load(path)
    except error_class as exc:
        message = str(exc)
        assert str(path) in message, f'{op} {key_path}: the error does not name the file: {exc}'
        names = [str(p) for p in key_path if isinstance(p, str)]
        if names:
            assert any(n in message for n in names), (
                f'{op} {key_path}: the error names none of {names}: {message}')
    except Exception as exc:  # noqa: B902 - any other exception is the failure under test
        raise AssertionError(f'{op} {key_path}: {type(exc).__name__} instead of '
                             f'{error_class.__name__}: {exc}') from exc


@pytest.mark.parametrize('loader', sorted(LOADERS))
def test_mutated_files_give_one_clear_error(loader: str, tmp_path_factory: pytest.TempPathFactory
                                            ) -> None:
    error_class, load, sources = LOADERS[loader]
    folder = tmp_path_factory.mktemp(loader)
    files = sources(folder)
    texts = [p.read_text(encoding='utf-8') for p in files]
    trees = [yaml.safe_load(t) for t in texts]
    for path in files:
        load(path)  # the committed file itself is valid
    target = folder / f'bad_{loader}.yaml'
    counts: dict[str, int] = {}

    @SETTINGS
    @given(st.integers(0, len(files) - 1).flatmap(
        lambda i: mutated(trees[i], texts[i])))
    def run(mutation: tuple[str, bytes, tuple]) -> None:
        op, data, key_path = mutation
        counts[op] = counts.get(op, 0) + 1
        target.write_bytes(data)
        check_one_clear_error(error_class, load, target, op, key_path)
    run()
    assert set(counts) == {'delete', 'replace', 'unknown', 'truncate', 'junk'}, counts


@pytest.mark.parametrize('loader', sorted(LOADERS))
@pytest.mark.parametrize('case', ['unknown_top_level_key', 'binary', 'not_a_mapping', 'empty'])
def test_each_loader_refuses_the_obvious_cases(loader: str, case: str, tmp_path: Path) -> None:
    error_class, load, sources = LOADERS[loader]
    source = sources(tmp_path)[0]
    data = yaml.safe_load(source.read_text(encoding='utf-8'))
    target = tmp_path / f'bad_{loader}.yaml'
    if case == 'unknown_top_level_key':
        data[UNKNOWN] = 1
        target.write_text(yaml.safe_dump(data), encoding='utf-8')
    elif case == 'binary':
        target.write_bytes(b'\x89PNG\r\n\x1a\n\x00\xff\xfe' + bytes(range(256)))
    elif case == 'not_a_mapping':
        target.write_text('- 1\n- 2\n', encoding='utf-8')
    else:
        target.write_text('', encoding='utf-8')
    with pytest.raises(error_class) as info:
        load(target)
    assert str(target) in str(info.value)
    if case == 'unknown_top_level_key':
        assert UNKNOWN in str(info.value)


def test_a_nan_in_each_file_names_the_key(tmp_path: Path) -> None:
    cases = [('scenario', SCENARIOS[0], ('timing', 'mpc_dt_s')),
             ('models', ROOT / 'config' / 'models.yaml', ('models', 'R1', 'a_x')),
             ('rulebase', _rulebase_file(tmp_path), ('learning_factors',))]
    for loader, source, key_path in cases:
        error_class, load, _ = LOADERS[loader]
        data = yaml.safe_load(source.read_text(encoding='utf-8'))
        node = _get(data, key_path[:-1])
        if loader == 'rulebase':
            data['q_table'][0][0] = math.nan
            key = 'q_table'
        else:
            node[key_path[-1]] = math.nan
            key = key_path[-1]
        target = tmp_path / f'nan_{loader}.yaml'
        target.write_text(yaml.safe_dump(data), encoding='utf-8')
        with pytest.raises(error_class, match=key):
            load(target)


# ------------------------------------------------------------------------------ executables
def _run(executable: str, package: str, *args: str, timeout_s: float = 60.0
         ) -> subprocess.CompletedProcess:
    exe = ROOT / 'install' / 'lib' / package / executable  # merged install (scripts/setup)
    if not exe.exists():
        pytest.skip(f'{exe} not built (run scripts/setup)')
    return subprocess.run([str(exe), '--ros-args', *args], capture_output=True, text=True,
                          timeout=timeout_s, env=dict(os.environ), start_new_session=True)


def _assert_refused(result: subprocess.CompletedProcess, name: str, bad: Path,
                    names_file: bool = True) -> None:
    err = result.stdout + result.stderr
    assert result.returncode != 0, f'{name} started with {bad}: {err[-2000:]}'
    assert 'Traceback' not in err, f'{name}: a traceback instead of a clear error:\n{err[-3000:]}'
    if names_file:
        lines = [ln for ln in err.splitlines() if str(bad) in ln]
        assert lines, f'{name}: no line of the output names {bad}:\n{err[-2000:]}'
    else:  # rclpy names the parameter, not the file it came from
        assert 'uav_id' in err or 'speed' in err, (
            f'{name}: the error does not name the parameter:\n{err[-2000:]}')


NODES = [('mpc_controller', 'uav_tactics_control', ['-r', '__ns:=/uav1', '-p', 'uav_id:=1']),
         ('tactic_decision', 'uav_tactics_decision', ['-r', '__ns:=/uav1', '-p', 'uav_id:=1']),
         ('sim', 'qball_driver', []),
         ('qball_driver', 'qball_driver', ['-r', '__ns:=/uav1', '-p', 'uav_id:=1', '-p',
                                           'gumstix_uri:=tcpip://127.0.0.1:9'])]


@pytest.mark.ros
@pytest.mark.parametrize('node,package,extra', NODES, ids=[n[0] for n in NODES])
@pytest.mark.parametrize('bad', ['scenario', 'params', 'params_type', 'rulebase'])
def test_executables_refuse_a_bad_file(node: str, package: str, extra: list[str], bad: str,
                                       tmp_path: Path) -> None:
    if bad == 'rulebase' and node != 'tactic_decision':
        pytest.skip('only tactic_decision reads a rule base')
    scenario = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'paper_sim.yaml').read_text(
        encoding='utf-8'))
    args = list(extra)
    if bad == 'scenario':
        del scenario['timing']['mpc_dt_s']
        scenario['timing']['inner_rate_hz'] = math.nan
        path = tmp_path / 'bad_scenario.yaml'
        path.write_text(yaml.safe_dump(scenario), encoding='utf-8')
        args += ['-p', f'scenario_file:={path}']
    else:
        good = tmp_path / 'scenario.yaml'
        if bad == 'rulebase':
            path = tmp_path / 'bad_rulebase.yaml'
            path.write_bytes(b'format_version: 1\nconsequents: [0, 1\n\x00\xff')
            scenario['decision']['rulebase'] = str(path)
        good.write_text(yaml.safe_dump(scenario), encoding='utf-8')
        args += ['-p', f'scenario_file:={good}']
        if bad == 'params':  # truncated YAML
            path = tmp_path / 'bad_params.yaml'
            path.write_text('/**:\n  ros__parameters:\n    uav_id: [1, 2\n', encoding='utf-8')
            args += ['--params-file', str(path)]
        elif bad == 'params_type':  # a string where the node declares a number
            param = 'speed' if node == 'sim' else 'uav_id'
            path = tmp_path / 'bad_params_type.yaml'
            path.write_text(f"/**:\n  ros__parameters:\n    {param}: 'one'\n", encoding='utf-8')
            if 'uav_id:=1' in args:  # the command line would override the file
                i = args.index('uav_id:=1')
                args = args[:i - 1] + args[i + 1:]
            args += ['--params-file', str(path)]
    result = _run(node, package, *args)
    _assert_refused(result, node, path, names_file=bad != 'params_type')
