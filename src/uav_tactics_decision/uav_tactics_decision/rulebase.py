"""
The versioned rule base file: learned consequents and Q-table (pure, no rclpy).

Format (``format_version: 1``), one YAML mapping::

    format_version: 1
    rule_order: <text>          # informative: how rule l maps to the fuzzy sets
    consequents: [45 x 0/1]     # what the controller uses: 0 = formation, 1 = encirclement
    q_table: [45 x [q(l,0), q(l,1)]]
    learning_factors: {alpha_q, alpha_q_end, gamma_q, eps_exp_start, eps_exp_end,
                       decision_period_s}
    reward_mode: paper | importance_weighted
    seed: <int>
    training_scenario: {...}    # free-form mapping of the trainer's settings
    training_summary: {...}     # free-form (e.g. mean returns of the first and last 100 missions)
    git_commit: <text>          # 'unknown' when not in a git checkout
    created: <ISO 8601 UTC>

The consequents are stored explicitly (the greedy policy of the Q-table, ties to formation) so that
a file can be read and reviewed without recomputing them; the loader does not require them to agree
with the Q-table.
"""

from dataclasses import dataclass, field
import datetime
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import numpy.typing as npt
from uav_tactics_decision.fuzzy import FuzzyController, N_RULES
import yaml

FORMAT_VERSION = 1
REWARD_MODES = ('paper', 'importance_weighted')
RULE_ORDER_TEXT = ('l = 15 * i_threat + 5 * j_importance + k_distance (from 0); '
                   'threat and importance sets SS MM LL, distance sets SS MS MM ML LL')


class RuleBaseError(ValueError):
    """A rule base file is missing, unreadable or invalid; the message names file and key."""


@dataclass(frozen=True)
class LearningFactors:
    """
    Learning factors of fuzzy Q-learning (SPEC §6.5).

    ``alpha_q``: learning rate of (26), decayed linearly over the missions to ``alpha_q_end``
    (None: constant, the value of SPEC §6.5); ``gamma_q``: discount of (25) per decision period;
    ``eps_exp_start`` and ``eps_exp_end``: exploration probability, decayed linearly over the
    missions; ``decision_period_s``: the decision period delta [s].
    """

    alpha_q: float = 0.1
    alpha_q_end: float | None = None
    gamma_q: float = 0.9
    eps_exp_start: float = 0.2
    eps_exp_end: float = 0.02
    decision_period_s: float = 0.5

    def __post_init__(self) -> None:
        if self.alpha_q_end is None:
            object.__setattr__(self, 'alpha_q_end', self.alpha_q)
        for name in ('alpha_q', 'alpha_q_end', 'gamma_q', 'eps_exp_start', 'eps_exp_end'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f'{name} must be a number in [0, 1]; got {value!r}')
        if self.alpha_q <= 0.0 or self.alpha_q_end <= 0.0:  # type: ignore[operator]
            raise ValueError(f'alpha_q and alpha_q_end must be > 0; got {self.alpha_q!r}, '
                             f'{self.alpha_q_end!r}')
        if self.gamma_q >= 1.0:
            raise ValueError(f'gamma_q must be < 1; got {self.gamma_q!r}')
        if not (isinstance(self.decision_period_s, (int, float))
                and math.isfinite(self.decision_period_s) and self.decision_period_s > 0.0):
            raise ValueError(f'decision_period_s must be > 0; got {self.decision_period_s!r}')

    def as_dict(self) -> dict[str, float]:
        """Return the factors as a plain mapping (the YAML form)."""
        return {'alpha_q': float(self.alpha_q),
                'alpha_q_end': float(self.alpha_q_end),  # type: ignore[arg-type]
                'gamma_q': float(self.gamma_q),
                'eps_exp_start': float(self.eps_exp_start), 'eps_exp_end': float(self.eps_exp_end),
                'decision_period_s': float(self.decision_period_s)}


def greedy_consequents(q_table: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Return the greedy action of each rule of a (45, 2) Q-table; ties go to 0 (formation)."""
    q = np.asarray(q_table, dtype=np.float64)
    if q.shape != (N_RULES, 2):
        raise ValueError(f'q_table must have shape ({N_RULES}, 2); got {q.shape}')
    return (q[:, 1] > q[:, 0]).astype(np.int64)


@dataclass(frozen=True)
class RuleBase:
    """
    A learned rule base (the contents of one rule base file).

    ``consequents``: 45 values in {0, 1}, rule order of :mod:`uav_tactics_decision.fuzzy`;
    ``q_table``: 45 rows ``(q(l, 0), q(l, 1))``. ``training_scenario`` and ``training_summary`` are
    free-form metadata.
    """

    consequents: tuple[int, ...]
    q_table: tuple[tuple[float, float], ...]
    learning_factors: LearningFactors = LearningFactors()
    reward_mode: str = 'importance_weighted'
    seed: int = 0
    training_scenario: Mapping[str, Any] = field(default_factory=dict)
    training_summary: Mapping[str, Any] = field(default_factory=dict)
    git_commit: str = 'unknown'
    created: str = ''
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if len(self.consequents) != N_RULES or any(a not in (0, 1) for a in self.consequents):
            raise ValueError(f'consequents must be {N_RULES} values in {{0, 1}}')
        if len(self.q_table) != N_RULES or any(
                len(row) != 2 or not all(math.isfinite(v) for v in row) for row in self.q_table):
            raise ValueError(f'q_table must be {N_RULES} rows of 2 finite numbers')
        if self.reward_mode not in REWARD_MODES:
            raise ValueError(
                f'reward_mode must be one of {REWARD_MODES}; got {self.reward_mode!r}')

    @classmethod
    def from_q_table(cls, q_table: npt.ArrayLike, **kwargs: Any) -> 'RuleBase':
        """Build a rule base whose consequents are the greedy policy of q_table."""
        q = np.asarray(q_table, dtype=np.float64)
        consequents = greedy_consequents(q)
        if 'created' not in kwargs:
            kwargs['created'] = utc_now_iso()
        return cls(consequents=tuple(int(a) for a in consequents),
                   q_table=tuple((float(r[0]), float(r[1])) for r in q), **kwargs)

    def q_array(self) -> npt.NDArray[np.float64]:
        """Return the Q-table as a (45, 2) float array."""
        return np.array(self.q_table, dtype=np.float64)

    def controller(self) -> FuzzyController:
        """Return the fuzzy controller with these consequents."""
        return FuzzyController(np.array(self.consequents))

    def as_dict(self) -> dict[str, Any]:
        """Return the YAML form of the rule base."""
        return {
            'format_version': int(self.format_version),
            'rule_order': RULE_ORDER_TEXT,
            'consequents': [int(a) for a in self.consequents],
            'q_table': [[float(r[0]), float(r[1])] for r in self.q_table],
            'learning_factors': self.learning_factors.as_dict(),
            'reward_mode': self.reward_mode,
            'seed': int(self.seed),
            'training_scenario': _plain(dict(self.training_scenario)),
            'training_summary': _plain(dict(self.training_summary)),
            'git_commit': self.git_commit,
            'created': self.created,
        }


def utc_now_iso() -> str:
    """Return the current UTC time as ISO 8601 with a trailing Z, to the second."""
    return datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')


def _plain(value: Any) -> Any:
    """Convert numpy scalars, tuples and arrays to plain YAML-safe Python values."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def _dump(key: str, value: Any) -> str:
    return yaml.safe_dump({key: value}, sort_keys=False, default_flow_style=False, width=99)


def rulebase_text(rulebase: RuleBase) -> str:
    """
    Return the YAML text of a rule base.

    The consequents and the Q-table are laid out by rule with the rule labels as comments, so
    that a reviewer can read the policy; every other key is plain ``yaml.safe_dump``.
    """
    from uav_tactics_decision.fuzzy import RULE_LABELS
    data = rulebase.as_dict()
    lines = ['# uav_tactics rule base of the fuzzy tactic decision (written by train_fql)']
    lines.append(_dump('format_version', data['format_version']).rstrip())
    lines.append(_dump('rule_order', data['rule_order']).rstrip())
    lines.append('# one line per (threat, importance); columns: distance SS MS MM ML LL')
    lines.append('consequents: [')
    cons = data['consequents']
    for row in range(N_RULES // 5):
        t, m, _ = RULE_LABELS[5 * row]
        vals = ', '.join(str(a) for a in cons[5 * row:5 * row + 5])
        sep = ',' if row < N_RULES // 5 - 1 else ' '
        lines.append(f'  {vals}{sep}  # threat {t}, importance {m}')
    lines.append(']')
    lines.append('q_table:  # [q(l, formation), q(l, encirclement)]')
    for rule, (q0, q1) in enumerate(data['q_table']):
        t, m, d = RULE_LABELS[rule]
        lines.append(f'  - [{q0!r}, {q1!r}]  # l={rule} threat {t} importance {m} distance {d}'
                     f' -> {cons[rule]}')
    for key in ('learning_factors', 'reward_mode', 'seed', 'training_scenario',
                'training_summary', 'git_commit', 'created'):
        lines.append(_dump(key, data[key]).rstrip())
    return '\n'.join(lines) + '\n'


def save_rulebase(rulebase: RuleBase, path: str | Path) -> None:
    """Write a rule base file (YAML; see :func:`rulebase_text`)."""
    Path(path).write_text(rulebase_text(rulebase), encoding='utf-8')


_REQUIRED_KEYS = ('format_version', 'consequents', 'q_table', 'learning_factors', 'reward_mode',
                  'seed', 'training_scenario', 'git_commit', 'created')


def load_rulebase(path: str | Path) -> RuleBase:
    """
    Read and validate a rule base file.

    Raises
    ------
    RuleBaseError
        With a message ``'<path>: key '<key>': <problem>'`` (or ``'<path>: <problem>'`` for the
        file itself).

    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except OSError as exc:
        raise RuleBaseError(f'{p}: cannot read the rule base file: {exc.strerror}') from None
    except UnicodeDecodeError as exc:
        raise RuleBaseError(f'{p}: not a UTF-8 text file: {exc.reason} at byte '
                            f'{exc.start}') from None
    except yaml.YAMLError as exc:
        raise RuleBaseError(f'{p}: not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise RuleBaseError(f'{p}: the rule base must be a YAML mapping')
    unknown = sorted(set(map(str, data)) - set(_REQUIRED_KEYS)
                     - {'rule_order', 'training_summary'})
    if unknown:
        raise RuleBaseError(f'{p}: key {unknown[0]!r}: unknown')

    def bad(key: str, problem: str) -> RuleBaseError:
        return RuleBaseError(f'{p}: key {key!r}: {problem}')

    for key in _REQUIRED_KEYS:
        if key not in data:
            raise bad(key, 'missing')
    version = data['format_version']
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise bad('format_version',
                  f'unsupported version {version!r} (this reader knows {FORMAT_VERSION})')

    consequents = data['consequents']
    if (not isinstance(consequents, list) or len(consequents) != N_RULES
            or any(isinstance(a, bool) or a not in (0, 1) for a in consequents)):
        raise bad('consequents', f'must be a list of {N_RULES} values, each 0 or 1')

    q_table = data['q_table']
    if (not isinstance(q_table, list) or len(q_table) != N_RULES
            or any(not isinstance(row, list) or len(row) != 2
                   or not all(_is_finite_number(v) for v in row) for row in q_table)):
        raise bad('q_table', f'must be a list of {N_RULES} rows of 2 finite numbers')

    factors = data['learning_factors']
    if not isinstance(factors, dict):
        raise bad('learning_factors', 'must be a mapping')
    known = set(LearningFactors.__dataclass_fields__)
    for name in factors:
        if name not in known:
            raise bad(f'learning_factors.{name}', f'unknown (known: {sorted(known)})')
        if not _is_finite_number(factors[name]):
            raise bad(f'learning_factors.{name}',
                      f'must be a finite number; got {factors[name]!r}')
    try:
        learning = LearningFactors(**{k: float(v) for k, v in factors.items()})
    except ValueError as exc:
        raise bad('learning_factors', str(exc)) from None

    if data['reward_mode'] not in REWARD_MODES:
        raise bad('reward_mode',
                  f'must be one of {list(REWARD_MODES)}; got {data["reward_mode"]!r}')
    seed = data['seed']
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise bad('seed', f'must be an integer; got {seed!r}')
    for key in ('training_scenario', 'training_summary'):
        if not isinstance(data.get(key, {}), dict):
            raise bad(key, 'must be a mapping')
    if isinstance(data['created'], (datetime.date, datetime.datetime)):
        data['created'] = data['created'].isoformat()  # an unquoted YAML timestamp
    for key in ('git_commit', 'created'):
        if not isinstance(data[key], str):
            raise bad(key, f'must be a string; got {data[key]!r}')

    return RuleBase(
        consequents=tuple(int(a) for a in consequents),
        q_table=tuple((float(r[0]), float(r[1])) for r in q_table),
        learning_factors=learning,
        reward_mode=data['reward_mode'],
        seed=seed,
        training_scenario=data['training_scenario'],
        training_summary=data.get('training_summary', {}),
        git_commit=data['git_commit'],
        created=data['created'],
        format_version=version,
    )


def _is_finite_number(value: object) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def load_controller(path: str | Path) -> FuzzyController:
    """Read a rule base file and return its fuzzy controller (RuleBaseError on a bad file)."""
    return load_rulebase(path).controller()
