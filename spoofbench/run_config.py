"""The options of one ``spoofbench run``, validated on construction.

Kept apart from :mod:`spoofbench.runner` (which executes a run) so that the CLI, a rerun
from a recorded ``config.json`` (:func:`load_run_config`) and the sweep build and check
the same object, with the same one-line errors. Detector names, their parameters and the
attack's options are checked here, before any episode is built; a parameter's type is
read off the class's constructor (its default, else its annotation).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from spoofbench.errors import ConfigError, one_line

#: Calibration traffic seeds start here, sensor seeds at twice this; any that a run's test
#: seeds use is skipped (:func:`calibration_seeds`).
CALIBRATION_SEED_BASE = 1_000_000

#: Names of the run's threshold rules (see :attr:`RunConfig.threshold_rule`).
THRESHOLD_RULES: tuple[str, ...] = ("far", "gamma")

#: Detector keywords a run sets itself: the ``info`` key is the detector's name, and a
#: failing detector is isolated rather than raised (``strict``).
RUN_OWNED_PARAMS: tuple[str, ...] = ("key", "strict")


@dataclass(frozen=True)
class RunConfig:
    """Every option of a run; recorded verbatim in the run folder's ``config.json``."""

    env: str = "highway"
    profile: str | None = None
    attack: str = "ramp"
    #: Attack options over the preset's (``--rate``, ``--param ATTACK.KEY=VALUE``).
    attack_options: dict[str, Any] = field(default_factory=dict)
    episodes: int = 20
    #: Detector names (default: every built-in). ``+NAME`` adds NAME to the others given,
    #: or to the built-ins when only ``+`` names are given; stored expanded.
    detectors: tuple[str, ...] = ()
    seed: int = 0
    target_far_per_hour: float = 1.0
    calibration_hours: float = 2.0
    out: str | None = None
    cache_dir: str | None = None
    stream: bool = False
    workers: int = 2
    #: How alarm thresholds are set (:data:`THRESHOLD_RULES`): ``"far"`` — every detector to
    #: ``target_far_per_hour`` on clean calibration data; ``"gamma"`` — the paper's rule:
    #: probabilities alarm at a fixed γ = 0.5, statistics are still calibrated.
    threshold_rule: str = "far"
    #: Parameter overrides by detector name: ``{"cusum": {"k": 0.5}}`` (``--param``).
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Modules or script paths imported first for the detectors/attacks they register
    #: (``--plugin``); script paths are stored absolute, so a rerun finds them.
    plugins: tuple[str, ...] = ()
    #: Seconds a detector may take to be judged before its row is marked timed out
    #: (``--detector-timeout``); None: the evaluation core's default.
    detector_timeout_s: float | None = None
    #: Run despite an implausible rate or cost (``--force``; :func:`check_plausible`).
    force: bool = False
    #: The attack rates of a curve run (``--rate 0.05,0.1,0.2``), ascending: every rate is
    #: scored on the same episodes and thresholds (docs/scoring.md, 'Curves'). Empty for a
    #: run at one rate, which stays ``attack_options["rate"]`` (one rate given here is
    #: moved there), so a one-rate run is recorded and named as before curves existed.
    rates: tuple[float, ...] = ()
    #: Drive every episode in closed loop (``--closed-loop``, docs/closed-loop.md): the ego
    #: steers by its fused estimate, so the attack moves the real car, and harm is the car's.
    closed_loop: bool = False
    #: Detectors whose alarm makes the closed-loop car fall back to dead reckoning (+ lane
    #: camera) in a second drive of every attacked episode (``--mitigate``); the harm avoided
    #: is measured against no mitigation and against the bound's alarm (docs/closed-loop.md,
    #: 'Mitigation in a run').
    mitigate: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _check_types(self)
        object.__setattr__(self, "plugins", load_plugins(self.plugins))
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if not (self.target_far_per_hour > 0 and math.isfinite(self.target_far_per_hour)):
            raise ConfigError(
                f"--target-far must be a positive number of false alarms per "
                f"hour, got {self.target_far_per_hour}"
            )
        if not (self.calibration_hours > 0 and math.isfinite(self.calibration_hours)):
            raise ConfigError(f"--calibration-hours must be > 0, got {self.calibration_hours}")
        if self.threshold_rule not in THRESHOLD_RULES:
            raise ConfigError(
                f"--threshold {self.threshold_rule!r}: give one of {', '.join(THRESHOLD_RULES)}"
            )
        if not (isinstance(self.workers, int) and self.workers >= 1):
            raise ConfigError(f"--workers must be a positive integer, got {self.workers!r}")
        cache = None if self.cache_dir is None else Path(self.cache_dir)
        if cache is not None and cache.exists() and not cache.is_dir():  # now, not minutes on
            raise ConfigError(
                f"--cache-dir {self.cache_dir}: is a file, not a folder; give a folder for the "
                "trajectory cache"
            )
        timeout = self.detector_timeout_s
        if timeout is not None and not (timeout > 0 and math.isfinite(timeout)):
            raise ConfigError(f"--detector-timeout must be a number of seconds > 0, got {timeout}")
        object.__setattr__(self, "detectors", expand_detectors(self.detectors))
        object.__setattr__(self, "attack_options", dict(self.attack_options))
        _normalise_rates(self)
        check_attack_options(self.attack, self.attack_options)
        if self.rates:  # the attack takes a rate of the type the rates are
            check_attack_options(self.attack, {**self.attack_options, "rate": self.rates[0]})
        object.__setattr__(self, "params", check_params(self.params, self.detectors))
        _check_closed_loop(self)

    @property
    def run_name(self) -> str:
        """The default run folder's name: readable (env, attack, rate, seed) and ended by
        :attr:`config_hash`, so runs of different configs never share a folder and a rerun
        of the same config replaces its own (docs/ARCHITECTURE.md, 'Run folders')."""
        rate = self.attack_options.get("rate")
        rate_txt = f"-r{rate:g}" if isinstance(rate, int | float) else ""
        if self.rates:
            rate_txt = f"-r{self.rates[0]:g}to{self.rates[-1]:g}"
        return (
            f"{Path(self.env).stem}-{Path(self.attack).stem}{rate_txt}-seed{self.seed}"
            f"-{self.config_hash}"
        )

    def recorded(self) -> dict[str, Any]:
        """Every option as config.json and metrics.json record it: the fields, less an
        empty ``rates`` (a one-rate run is recorded, and hashed, as before curves
        existed) and an open-loop run's ``closed_loop``/``mitigate`` (likewise)."""
        from dataclasses import asdict

        options = asdict(self)
        for name in ("rates", "closed_loop", "mitigate"):  # recorded only where they are set
            if not options[name]:
                del options[name]
        return options

    @property
    def config_hash(self) -> str:
        """8 hex digits of a hash of every option that can change a result (all but
        :data:`NOT_RESULT_FIELDS`)."""
        from spoofbench.atomic import dumps_json

        options = {k: v for k, v in self.recorded().items() if k not in NOT_RESULT_FIELDS}
        return hashlib.sha256(dumps_json(options).encode()).hexdigest()[:8]


#: Options that never change a result, left out of :attr:`RunConfig.config_hash`: where it
#: is written and cached, how many processes, batch or streamed scoring (the same numbers,
#: tests/test_runner.py), and whether implausible options were forced.
NOT_RESULT_FIELDS: tuple[str, ...] = ("out", "cache_dir", "workers", "stream", "force")


def attack_options_at(config: RunConfig, rate: float | None) -> dict[str, Any]:
    """The attack options of ``config`` at one of its rates (None: as given, one rate)."""
    return dict(config.attack_options) if rate is None else {**config.attack_options, "rate": rate}


def _check_closed_loop(config: RunConfig) -> None:
    """``--mitigate`` names detectors the run scores, once each, in a closed-loop run at
    one rate; one line otherwise."""
    names = tuple(config.mitigate)
    object.__setattr__(config, "mitigate", names)
    if not names:
        return
    if not config.closed_loop:
        raise ConfigError(
            "--mitigate makes the car fall back on an alarm, and only a closed-loop run "
            "drives the car; add --closed-loop"
        )
    if config.rates:
        raise ConfigError(
            "--mitigate measures harm at one attack rate; give one --rate (a curve run "
            "of several rates cannot mitigate)"
        )
    scored = run_detectors(config.detectors)
    for name in names:
        if not isinstance(name, str) or name not in scored:
            raise ConfigError(
                f"--mitigate {name}: not a detector this run scores ({', '.join(scored)}); "
                "name one of them, or add it with --detector +NAME"
            )
        if names.count(name) > 1:
            raise ConfigError(f"--mitigate {name} is given twice; give each detector once")


def _normalise_rates(config: RunConfig) -> None:
    """``rates`` as ascending floats, each a number > 0 and given once; a single rate moves
    to ``attack_options["rate"]``. One line naming the bad rate otherwise."""
    rates = config.rates
    for rate in rates:
        if isinstance(rate, bool) or not isinstance(rate, int | float):
            raise ConfigError(f"--rate must be numbers, got {rate!r} in {list(rates)!r}")
        if not (rate > 0 and math.isfinite(rate)):
            raise ConfigError(f"--rate {rate!r}: every rate must be a finite number > 0")
    values = sorted(float(r) for r in rates)
    twice = sorted({r for r in values if values.count(r) > 1})
    if twice:
        raise ConfigError(f"--rate {twice[0]:g} is given twice; give each rate once")
    if values and "rate" in config.attack_options:
        raise ConfigError(
            f"--rate: both rates {values} and the attack option rate="
            f"{config.attack_options['rate']!r} are given; give one"
        )
    if len(values) == 1:
        config.attack_options["rate"] = values[0]
        values = []
    object.__setattr__(config, "rates", tuple(values))


def calibration_seeds(
    seed: int, episodes: int, calibration_hours: float, duration_s: float
) -> list[tuple[int, int]]:
    """The ``(traffic seed, sensor seed)`` of every clean calibration episode of a run
    whose test episodes use seeds ``seed .. seed + episodes - 1`` (as traffic and as
    sensor seeds).

    Neither kind of seed is ever a test seed, whatever ``seed`` is, so calibration never
    replays the test traffic and the held-out clean twins are never calibration data.
    Every calibration episode is its own drive: a threshold for one false alarm an hour is
    an extreme quantile, and it is set by the manoeuvres of the traffic as much as by the
    sensor noise, so replaying a few drives with fresh noise would calibrate to those
    drives. Traffic seeds start at :data:`CALIBRATION_SEED_BASE` and are the same for every
    ``--seed`` (simulated once, then cached); sensor seeds start at twice the base. See
    docs/evaluation.md, 'Calibration and test data'.
    """
    count = calibration_count(calibration_hours, duration_s)
    test = range(seed, seed + episodes)
    traffic = _seeds_outside(CALIBRATION_SEED_BASE, count, test)
    sensor = _seeds_outside(2 * CALIBRATION_SEED_BASE, count, test)
    return list(zip(traffic, sensor, strict=True))


def calibration_count(calibration_hours: float, duration_s: float) -> int:
    """Clean calibration episodes of ``duration_s`` seconds behind ``calibration_hours``."""
    return max(1, math.ceil(calibration_hours * 3600 / duration_s))


# -- plausibility ------------------------------------------------------------------------------
#: Largest plausible attack rate per rate unit (:attr:`spoofbench.attacks.Attack.rate_unit`):
#: beyond these the offsets leave any road (100 m/s is 6 km a minute) and soon what the
#: observations can represent (from about 1e7 m they leave the declared space).
RATE_LIMITS: dict[str, float] = {"m/s": 100.0, "m/s²": 10.0, "m": 10_000.0}

#: Rough seconds of work per frame on two cores (measured on the main job): simulating a
#: drive's traffic (a cold cache), building an episode from a cached drive (sensors, the
#: attack), and one detector's fit or scoring.
SIMULATE_S_PER_FRAME = 5e-3
BUILD_S_PER_FRAME = 4e-4
DETECTOR_S_PER_FRAME = 5e-5

#: Estimated seconds of work above which a run is refused without ``--force``.
COST_LIMIT_S = 6 * 3600.0


@dataclass(frozen=True)
class Cost:
    """What a run will do, for the refusal of a huge one and the first line of its log."""

    test_frames: float
    calibration_frames: float
    seconds: float

    @property
    def frames(self) -> float:
        return self.test_frames + self.calibration_frames


def estimate_cost(config: RunConfig, n_rows: int, duration_s: float, detectors: int) -> Cost:
    """Frames a run builds and scores, and the seconds they take with a cold cache
    (``n_rows`` frames per episode of ``duration_s``; computed without listing the
    calibration seeds, so an absurd ``calibration_hours`` costs nothing to refuse)."""
    drives_test = float(config.episodes)
    drives_cal = float(calibration_count(config.calibration_hours, duration_s))
    # An attacked episode per rate and one clean twin: one drive.
    test_frames = (max(1, len(config.rates)) + 1.0) * drives_test * n_rows
    cal_frames = drives_cal * n_rows
    per_built = BUILD_S_PER_FRAME + max(1, detectors) * DETECTOR_S_PER_FRAME
    seconds = (drives_test + drives_cal) * n_rows * SIMULATE_S_PER_FRAME + (
        test_frames + cal_frames
    ) * per_built
    return Cost(test_frames, cal_frames, seconds)


def say_seconds(seconds: float) -> str:
    """``40 s``, ``12 min``, ``3.5 h``, ``4.2e+07 h``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    hours = seconds / 3600
    return f"{hours:.1f} h" if hours < 1000 else f"{hours:.2g} h"


def check_plausible(config: RunConfig, *, rate: float | None, rate_unit: str, cost: Cost) -> None:
    """Refuse, unless ``config.force``, an attack rate beyond :data:`RATE_LIMITS` or a run
    whose estimated cost exceeds :data:`COST_LIMIT_S`; one line naming the option and the
    estimate."""
    if config.force:
        return
    limit = RATE_LIMITS.get(rate_unit)
    if rate is not None and limit is not None and rate > limit:
        raise ConfigError(
            f"--rate {rate:g}: beyond the plausible {limit:g} {rate_unit} for this attack "
            f"(its offsets would leave any road, and soon what the observations can "
            f"represent); "
            "give a smaller rate, or --force to run it anyway"
        )
    if cost.seconds > COST_LIMIT_S:
        option = (
            f"--calibration-hours {config.calibration_hours:g}"
            if cost.calibration_frames >= cost.test_frames
            else f"--episodes {config.episodes}"
        )
        raise ConfigError(
            f"{option}: about {cost.frames:.2g} frames to build and score, an estimated "
            f"{say_seconds(cost.seconds)} of work with a cold cache (refused above "
            f"{say_seconds(COST_LIMIT_S)}); give less, or --force to run it anyway"
        )


def _seeds_outside(start: int, count: int, avoid: range) -> list[int]:
    """``count`` consecutive seeds from ``start`` on, skipping those in ``avoid``."""
    out: list[int] = []
    candidate = start
    while len(out) < count:
        if candidate in avoid:
            candidate = avoid.stop
            continue
        out.append(candidate)
        candidate += 1
    return out


# -- field types -------------------------------------------------------------------------------
_OPTION_OF = {
    "env": "--env",
    "profile": "--profile",
    "attack": "--attack",
    "attack_options": "attack options",
    "episodes": "--episodes",
    "detectors": "--detector",
    "seed": "--seed",
    "target_far_per_hour": "--target-far",
    "calibration_hours": "--calibration-hours",
    "out": "--out",
    "cache_dir": "--cache-dir",
    "stream": "--stream",
    "workers": "--workers",
    "threshold_rule": "--threshold",
    "params": "--param",
    "plugins": "--plugin",
    "detector_timeout_s": "--detector-timeout",
    "force": "--force",
    "rates": "--rate",
    "closed_loop": "--closed-loop",
    "mitigate": "--mitigate",
}
_NUMBER = (int, float)
_TYPES: dict[str, tuple[tuple[type, ...], str, bool]] = {
    # field: (accepted types, what to say, None allowed)
    "env": ((str,), "a scenario name or .toml path", False),
    "profile": ((str,), "a sensor profile name", True),
    "attack": ((str,), "an attack preset, family or .toml path", False),
    "attack_options": ((dict,), "a table of attack options", False),
    "episodes": ((int,), "a whole number", False),
    "detectors": ((tuple, list), "a list of detector names", False),
    "seed": ((int,), "a whole number >= 0", False),
    "target_far_per_hour": (_NUMBER, "a number", False),
    "calibration_hours": (_NUMBER, "a number", False),
    "out": ((str,), "a folder path", True),
    "cache_dir": ((str,), "a folder path", True),
    "stream": ((bool,), "true or false", False),
    "workers": ((int,), "a whole number", False),
    "threshold_rule": ((str,), f"one of {', '.join(THRESHOLD_RULES)}", False),
    "params": ((dict,), "a table {detector: {key: value}}", False),
    "plugins": ((tuple, list), "a list of modules or .py paths", False),
    "detector_timeout_s": (_NUMBER, "a number of seconds", True),
    "force": ((bool,), "true or false", False),
    "rates": ((tuple, list), "a list of attack rates", False),
    "closed_loop": ((bool,), "true or false", False),
    "mitigate": ((tuple, list), "a list of detector names", False),
}


def _check_types(config: RunConfig) -> None:
    """Each field's type, so a hand-edited ``config.json`` fails in one line, not deep
    inside the run."""
    for name, (kinds, what, nullable) in _TYPES.items():
        value = getattr(config, name)
        if value is None and nullable:
            continue
        bad_bool = isinstance(value, bool) and bool not in kinds
        if bad_bool or not isinstance(value, kinds):
            raise ConfigError(f"{_OPTION_OF[name]} must be {what}, got {value!r}")
    if config.seed < 0:
        raise ConfigError(f"--seed must be a whole number >= 0, got {config.seed}")
    for name in config.detectors:
        if not isinstance(name, str) or not name.strip("+ "):
            raise ConfigError(f"--detector needs a detector name, got {name!r}")


def load_plugins(plugins: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Import each plugin (idempotent); script paths come back absolute."""
    from spoofbench.registry import is_plugin_file, load_plugin

    out = []
    for spec in plugins:
        if not isinstance(spec, str):
            raise ConfigError(f"--plugin needs a module name or a .py path, got {spec!r}")
        module = load_plugin(spec)
        path = getattr(module, "__file__", None)
        out.append(str(Path(path).resolve()) if is_plugin_file(spec) and path else spec)
    return tuple(out)


# -- detectors -------------------------------------------------------------------------------
def expand_detectors(names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The detector names a run scores: ``+NAME`` adds to the plain names given, or to the
    built-ins when none is; ``()`` stays ``()`` (the runner's default, every built-in)."""
    plain = [n for n in names if not n.startswith("+")]
    added = [n[1:].strip() for n in names if n.startswith("+")]
    if added and not plain:
        from spoofbench.detectors import builtin_detectors

        plain = builtin_detectors()
    out: list[str] = []
    for name in [*plain, *added]:
        if name in out:
            raise ConfigError(f"--detector {name} is given twice; give each detector once")
        out.append(name)
    return tuple(out)


def run_detectors(detectors: tuple[str, ...]) -> list[str]:
    """The names a run with ``RunConfig.detectors == detectors`` scores."""
    if detectors:
        return list(detectors)
    from spoofbench.detectors import builtin_detectors

    return builtin_detectors()


def detector_param_names(cls: type) -> list[str]:
    """What ``--param NAME.KEY`` may set on a detector class (not what the run owns)."""
    return [p for p in cls.param_names() if p not in RUN_OWNED_PARAMS]


def check_params(
    params: Mapping[str, Any], detectors: tuple[str, ...]
) -> dict[str, dict[str, Any]]:
    """Check ``{detector: {key: value}}`` against the run's detectors and each class's
    constructor: a known detector of this run, a parameter it has, a value of its type
    and one its constructor accepts. Returns a plain-dict copy."""
    if not params:
        return {}
    from spoofbench.detectors import DETECTORS

    names = run_detectors(detectors)
    out: dict[str, dict[str, Any]] = {}
    for name, given in params.items():
        if not isinstance(name, str) or not isinstance(given, Mapping):
            raise ConfigError(
                f"--param: params must map a detector name to {{key: value}}, got "
                f"{name!r}: {given!r}; e.g. --param cusum.k=0.5"
            )
        try:
            cls = DETECTORS.get(name)
        except ConfigError as exc:
            raise ConfigError(f"--param {name}.KEY: {exc}") from None
        if name not in names:
            raise ConfigError(
                f"--param {name}.KEY: detector {name!r} is not in this run (its detectors: "
                f"{', '.join(names)}); add it with --detector +{name}"
            )
        allowed = detector_param_names(cls)
        signature = cls.constructor_parameters()
        for key, value in given.items():
            where = f"--param {name}.{key}"
            if key not in allowed:
                raise ConfigError(
                    f"{where}: detector {name!r} has no parameter {key!r}; its parameters: "
                    f"{', '.join(allowed) or '(none)'}"
                )
            check_value_type(where, f"detector {name!r}", key, value, signature.get(key), allowed)
        try:
            cls(**given)
        except ConfigError as exc:
            raise ConfigError(f"--param {name}: {exc}") from None
        except Exception as exc:
            raise ConfigError(
                f"--param {name}: detector {name!r} rejected {dict(given)!r} ({one_line(exc)})"
            ) from None
        out[name] = dict(given)
    return out


# -- the attack ------------------------------------------------------------------------------
def check_attack_options(attack: str, options: Mapping[str, Any]) -> None:
    """Each option is one the attack's class takes, of its type (values are then checked
    when the runner builds the attack)."""
    if not options:
        return
    from spoofbench.attacks import RETIRED_OPTIONS, attack_class, option_parameters

    cls = attack_class(attack)
    signature = option_parameters(cls)
    allowed = list(signature)
    label = Path(str(attack)).stem
    for key, value in options.items():
        where = f"--param {label}.{key}"
        if key in RETIRED_OPTIONS:
            raise ConfigError(f"{where}: option {key!r} was replaced by {RETIRED_OPTIONS[key]}")
        if key not in signature:
            raise ConfigError(
                f"{where}: attack {label!r} has no option {key!r}; its options: "
                f"{', '.join(allowed)}"
            )
        check_value_type(where, f"attack {label!r}", key, value, signature[key], allowed)


# -- value types -----------------------------------------------------------------------------
_KIND_NAMES = {bool: "true or false", int: "a whole number", float: "a number", str: "a string"}
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z_0-9.]*")


def _accepted(param: inspect.Parameter) -> tuple[set[type], bool] | None:
    """Types a parameter accepts and whether None is one, read off its default and its
    annotation; None when neither says (anything goes)."""
    kinds: set[type] = set()
    nullable = False
    if param.default is None:
        nullable = True
    elif isinstance(param.default, bool | int | float | str):
        kinds.add(type(param.default))
    annotation = param.annotation
    if annotation is not param.empty:
        if isinstance(annotation, str):
            text = annotation
        elif isinstance(annotation, type):
            text = annotation.__name__
        else:
            text = str(annotation)
        tokens = {t.rpartition(".")[2] for t in _TOKEN.findall(text)}
        if tokens & {"Any", "object"}:
            return None
        for token, kind in (("bool", bool), ("int", int), ("float", float), ("str", str)):
            if token in tokens:
                kinds.add(kind)
        if "Path" in tokens:
            kinds.add(str)
        nullable = nullable or bool(tokens & {"None", "Optional"})
    if not kinds:
        return None
    if float in kinds:
        kinds.add(int)  # 1 is a fine float
    return kinds, nullable


def check_value_type(
    where: str,
    owner: str,
    key: str,
    value: Any,
    param: inspect.Parameter | None,
    allowed: list[str],
) -> None:
    """Raise a one-line error when ``value`` is not of the type ``param`` takes."""
    accepted = None if param is None else _accepted(param)
    if accepted is None:
        return
    kinds, nullable = accepted
    if (value is None and nullable) or (value is not None and type(value) in kinds):
        return
    shown = [k for k in (bool, int, float, str) if k in kinds and not (k is int and float in kinds)]
    wanted = " or ".join(_KIND_NAMES[k] for k in shown) + (" or null" if nullable else "")
    listing = "options" if owner.startswith("attack") else "parameters"
    raise ConfigError(
        f"{where}={json.dumps(value)}: {owner} takes {wanted} for {key}, not "
        f"{_describe(value)}; its {listing}: {', '.join(allowed)}"
    )


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    return {bool: "true/false", int: "a whole number", float: "a number", str: "a string"}.get(
        type(value), f"a {type(value).__name__}"
    )


# -- a recorded run ----------------------------------------------------------------------------
def load_run_config(path: str | Path) -> RunConfig:
    """The :class:`RunConfig` recorded in a run folder's ``config.json`` (its ``options``).

    Anything that is not such a file is one line naming it and what is wrong.
    """
    path = Path(path)
    hint = "give the config.json of a run folder (results/runs/NAME/config.json)"
    if path.is_dir():
        if (path / "config.json").is_file():
            path = path / "config.json"
        else:
            raise ConfigError(f"--config {path}: a folder without config.json; {hint}")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"--config {path}: no such file; {hint}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--config {path}: cannot read it ({exc}); {hint}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"--config {path}: not valid JSON (line {exc.lineno}, column {exc.colno}: "
            f"{exc.msg}); {hint}"
        ) from None
    if not isinstance(data, dict) or not isinstance(data.get("options"), dict):
        found = sorted(data)[:6] if isinstance(data, dict) else type(data).__name__
        what = (
            "a run's metrics.json, not its config.json"
            if isinstance(data, dict)
            and ("detectors" in data or "rates" in data)
            and "config" in data
            else f"not a run's config (no 'options' table; found {found})"
        )
        raise ConfigError(f"--config {path}: {what}; {hint}")
    options = dict(data["options"])
    known = {f.name for f in fields(RunConfig)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ConfigError(
            f"--config {path}: unknown option(s) {', '.join(unknown)} in 'options' (written "
            f"by another spoofbench version?); known: {', '.join(sorted(known))}"
        )
    for key in ("detectors", "plugins", "rates", "mitigate"):
        if isinstance(options.get(key), list):
            options[key] = tuple(options[key])
    try:
        return RunConfig(**options)
    except ConfigError as exc:
        raise ConfigError(f"--config {path}: {exc}") from None
