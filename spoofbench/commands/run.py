"""``spoofbench run``: the main job — every detector on one attack, at a calibrated FAR.

Every option's parser default is None, so the command can tell an option the user gave
from one left out: left-out ones come from :class:`~spoofbench.run_config.RunConfig`'s
defaults, or from a recorded run with ``--config``, which given options override.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from spoofbench.atomic import dumps_json
from spoofbench.commands.common import (
    add_attack_options,
    add_plugin_option,
    add_scenario_options,
    attack_options,
    finite_float,
    named_param,
    positive_float,
    positive_int,
)
from spoofbench.errors import ConfigError

EPILOG = """\
detectors:
  --detector NAME      only NAME (repeat for several)
  --detector +NAME     NAME in addition to the default set (every built-in), or to the
                       plain names given; e.g. --detector +mine --plugin mine.py

parameters:
  --param NAME.KEY=VALUE sets parameter KEY of detector NAME (see 'spoofbench detectors'
  and the class's constructor) or option KEY of the attack (NAME: the attack's name, e.g.
  ramp, or 'attack'). VALUE is read as JSON when it parses (0.5, 3, true, null, "x"),
  else as text. An unknown name or key, or a value of the wrong type, is an error that
  lists the valid keys. Examples: --param cusum.k=0.3 --param meander.period_s=20

curves:
  --rate 0.05,0.1,0.2,0.5,1,2 scores every rate on the same episodes (seeds, onsets,
  clean twins) and the same thresholds: one table per rate, and curve.png / curve.csv
  (median delay against rate), curve-detection.png (share detected within 20 s, the
  minimum detectable rate's measure) and curve-offset.png (offset at detection, the
  0.895 m harm line) in the run folder, one line per detector, the bound dashed
  (docs/scoring.md, 'Curves').

closed loop:
  spoofbench run --closed-loop --profile rtk --attack fusionripper --mitigate cusum
  drives every episode in closed loop (the car follows its spoofed estimate; the clean
  calibration drives too), times each alarm against the real car's harm (before_off_road:
  before it deviates 0.895 m from its lane centre), then drives the attacked episodes again
  with the car falling back on cusum's alarm and on the bound's, and prints the harm
  avoided (docs/closed-loop.md, 'Mitigation in a run').

rerunning a run:
  spoofbench run --config results/runs/NAME/config.json
  reruns the recorded options (plugins included) into a fresh folder NAME-rerun (or
  --out), then reports every metric that differs from the recorded metrics.json
  ("identical" when none). Options given beside --config override the recorded ones;
  --detector +NAME adds to the recorded detectors.

run folders:
  a run is written whole beside its folder and renamed into place when complete: the
  folder holds the previous result or the new one, never a mix, and a run that fails or
  is interrupted leaves nothing behind. The default name ends in a hash of every option
  that changes a result, so another config never replaces it. A second run writing the
  same folder at the same time is refused, as is a folder holding other files.

exit status:
  0 done; 3 a detector beat the bound by more than the sampling error (the table, its
  notes and metrics.json's bound_beaten say which): the bound is wrong for that run;
  130 interrupted (Ctrl-C).
"""

#: Exit status of a run in which a detector beat the bound (docs/scoring.md, 'The bound').
BOUND_BEATEN_EXIT = 3

#: Parser destination → RunConfig field, for the options that are RunConfig fields.
_FIELDS = {
    "env": "env",
    "profile": "profile",
    "attack": "attack",
    "episodes": "episodes",
    "seed": "seed",
    "target_far": "target_far_per_hour",
    "calibration_hours": "calibration_hours",
    "out": "out",
    "cache_dir": "cache_dir",
    "stream": "stream",
    "workers": "workers",
    "threshold": "threshold_rule",
    "detector_timeout": "detector_timeout_s",
    "force": "force",
    "closed_loop": "closed_loop",
}
#: Fields that may name a file or folder: recorded absolute, so a rerun from another
#: working directory finds them.
_PATHS = ("env", "attack", "cache_dir")
#: Aliases for the attack's parameters, beside the attack's own name.
ATTACK_ALIASES = ("attack",)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "run",
        help="score detectors on attacked synthetic episodes (the main job)",
        description="Build paired attacked/clean episodes, calibrate every detector's "
        "threshold on clean episodes whose traffic and sensor seeds are never test seeds, "
        "score all detectors on identical frames, print a table and write a run folder "
        "under results/runs/.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_scenario_options(parser)
    parser.add_argument(
        "--episodes",
        type=positive_int,
        default=20,
        help="number of test episodes (seeds SEED..SEED+N-1; default: 20)",
    )
    parser.add_argument(
        "--detector",
        action="append",
        default=[],
        metavar="[+]NAME",
        help="detector to score (repeatable; default: every built-in; +NAME adds NAME to "
        "the default set; see 'spoofbench detectors')",
    )
    parser.add_argument(
        "--param",
        type=named_param,
        action="append",
        default=[],
        metavar="NAME.KEY=VALUE",
        help="a detector's parameter or the attack's option, repeatable (e.g. "
        "cusum.k=0.3, meander.period_s=20; see below)",
    )
    add_plugin_option(parser)
    add_attack_options(
        parser,
        default="ramp",
        rate_type=rate_list,
        rate_metavar="RATE[,RATE...]",
        rate_help=(
            "attack rate: m/s (ramp, meander), m/s^2 (drift), m (step); several "
            "separated by commas score every rate on the same episodes and thresholds "
            "and draw the curves (see 'curves' below)"
        ),
    )
    cal = parser.add_argument_group("calibration")
    cal.add_argument(
        "--target-far",
        type=positive_float,
        default=1.0,
        metavar="PER_HOUR",
        help="false alarms per hour of clean driving that statistic "
        "thresholds are set to (default: 1)",
    )
    cal.add_argument(
        "--calibration-hours",
        type=positive_float,
        default=2.0,
        metavar="HOURS",
        help="hours of clean calibration driving (default: 2, enough to "
        "resolve 1 false alarm per hour; more give a steadier threshold)",
    )
    cal.add_argument(
        "--threshold",
        choices=("far", "gamma"),
        default="far",
        help="far: every detector's threshold set to --target-far on clean calibration "
        "data; gamma: the paper's rule, probabilities alarm at a fixed 0.5 and statistics "
        "are calibrated (default: far)",
    )
    parser.add_argument(
        "--config",
        default=None,
        metavar="RUN/config.json",
        help="rerun a recorded run with its options (given options override them) into a "
        "fresh folder, and report any metric that differs from its metrics.json",
    )
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="run folder to write, replaced whole when the run completes (default: "
        "results/runs/<env>-<attack>-r<rate>-seed<seed>-<config hash>; with --config: "
        "<recorded folder>-rerun)",
    )
    parser.add_argument(
        "--detector-timeout",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help="seconds a detector may take to be calibrated and scored before its row is "
        "marked timed out, the others kept (default: the evaluation core's, which no real "
        "detector reaches)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        default=None,
        help="run even with an implausible --rate or an estimated cost of hours "
        "(--episodes, --calibration-hours), which are refused otherwise",
    )
    loop = parser.add_argument_group("closed loop (docs/closed-loop.md)")
    loop.add_argument(
        "--closed-loop",
        action="store_true",
        default=None,
        help="drive every episode in closed loop: the ego steers by its fused estimate, so "
        "the attack moves the real car and harm is the car's (needs a profile whose car keeps "
        "its lane: rtk, or automotive-lane with a lane camera)",
    )
    loop.add_argument(
        "--mitigate",
        action="append",
        default=None,
        metavar="NAME",
        help="with --closed-loop: drive the attacked episodes again, the car falling back to "
        "dead reckoning (+ lane camera) from NAME's first alarm, and report the harm avoided "
        "beside the bound's (repeatable)",
    )
    parser.add_argument(
        "--stream",
        action="store_true",
        help="score by stepping every detector as a stacked gymnasium "
        "wrapper on the replayed episode, one frame at a time (slower; "
        "the same numbers as the default batch path)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=2,
        help="processes that calibrate and score detectors in parallel "
        "(default: 2; the numbers do not depend on it)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the metrics as JSON on stdout instead of the table",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    # None marks "not given": the real defaults are RunConfig's (or the recorded run's).
    parser.set_defaults(func=run, **dict.fromkeys(_FIELDS))


# -- --rate: one rate or a curve's list ------------------------------------------------------
def rate_list(text: str) -> list[float]:
    """``--rate``: one rate (``0.2``) or several separated by commas (``0.05,0.1,0.2``),
    each a number > 0, given once; the bad item is named."""
    items = [item.strip() for item in text.split(",")]
    if any(not item for item in items):
        raise argparse.ArgumentTypeError(
            f"{text!r} has an empty item; give rates separated by commas (e.g. 0.05,0.1,0.2)"
        )
    rates = []
    for item in items:
        try:
            rate = finite_float(item)
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(
                f"{exc}" + (f" (in {text!r})" if len(items) > 1 else "")
            ) from None
        if rate <= 0:
            raise argparse.ArgumentTypeError(
                f"{item!r} must be > 0" + (f" (in {text!r})" if len(items) > 1 else "")
            )
        if rate in rates:
            raise argparse.ArgumentTypeError(
                f"{text!r} gives the rate {rate:g} twice; give each rate once"
            )
        rates.append(rate)
    return rates


# -- from arguments to a RunConfig -----------------------------------------------------------
def split_params(
    params: list[tuple[str, str, Any]], attack: str
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """``--param`` triples → ``(detector params, attack options)``. NAME is the attack's
    when it is the attack's name (its file stem for a path) or ``attack``."""
    detectors: dict[str, dict[str, Any]] = {}
    options: dict[str, Any] = {}
    names = {Path(str(attack)).stem, str(attack), *ATTACK_ALIASES}
    for name, key, value in params:
        if name in names:
            options[key] = value
        else:
            detectors.setdefault(name, {})[key] = value
    return detectors, options


def config_from_args(args: argparse.Namespace) -> tuple[Any, Path | None]:
    """The run's :class:`RunConfig` and, with ``--config``, the recorded config's path."""
    from dataclasses import asdict

    from spoofbench.attacks import merge_options
    from spoofbench.run_config import (
        RunConfig,
        expand_detectors,
        load_run_config,
        run_detectors,
    )

    recorded_path = None
    if args.config is not None:
        recorded = load_run_config(args.config)
        recorded_path = Path(args.config)
        if recorded_path.is_dir():
            recorded_path = recorded_path / "config.json"
        base = asdict(recorded)
        base["out"] = None  # a rerun never overwrites the recorded folder
    else:
        base = asdict(RunConfig())
    options = dict(base)
    for dest, name in _FIELDS.items():
        value = getattr(args, dest, None)
        if value is not None:
            options[name] = _absolute(value) if name in _PATHS else value
    if options.get("out") is None and recorded_path is not None:
        options["out"] = str(fresh_folder(recorded_path.parent))
    attack_changed = args.attack is not None and args.attack != base["attack"]
    det_params, attack_params = split_params(args.param, options["attack"])
    flags = {k: v for k, v in attack_options(args).items() if v is not None}
    recorded_attack = {} if attack_changed else dict(base["attack_options"])
    if attack_changed or "rate" in attack_params:  # recorded rates go with the attack's options
        options["rates"] = ()
    if "rate" in flags:  # given rates replace the recorded rate or rates
        given = flags.pop("rate")
        recorded_attack.pop("rate", None)
        options["rates"] = ()
        if len(given) == 1:
            flags["rate"] = given[0]
        else:
            options["rates"] = tuple(given)
    clash = sorted(set(flags) & set(attack_params))
    if clash:
        raise ConfigError(
            f"--param {options['attack']}.{clash[0]} and the option for {clash[0]} are both "
            "given; give one"
        )
    options["attack_options"] = merge_options(recorded_attack, {**flags, **attack_params})
    params = {k: dict(v) for k, v in base["params"].items()}
    if args.detector:
        plus = all(n.startswith("+") for n in args.detector)
        options["detectors"] = expand_detectors(
            (*base["detectors"], *args.detector) if plus else tuple(args.detector)
        )
        kept = run_detectors(options["detectors"])
        params = {k: v for k, v in params.items() if k in kept}  # recorded, still scored
    for name, given in det_params.items():
        params[name] = {**params.get(name, {}), **given}
    options["params"] = params
    if args.mitigate is not None:
        options["mitigate"] = tuple(args.mitigate)
    options["plugins"] = (*base["plugins"], *(p for p in args.plugin if p not in base["plugins"]))
    return RunConfig(**options), recorded_path


def _absolute(value: str) -> str:
    """``value`` as an absolute path when it names an existing file or folder."""
    path = Path(value).expanduser()
    is_path = value.endswith(".toml") or "/" in value or path.is_dir()
    return str(path.resolve()) if is_path and path.exists() else value


def fresh_folder(recorded: Path) -> Path:
    """``RUN-rerun``, or ``RUN-rerun2``, … : the first that does not exist."""
    for i in range(1, 10_000):
        candidate = recorded.with_name(f"{recorded.name}-rerun{'' if i == 1 else i}")
        if not candidate.exists():
            return candidate
    raise ConfigError(f"--config: no free rerun folder beside {recorded}; give --out")


# -- comparing a rerun ------------------------------------------------------------------------
#: Fields of a detector's metrics that describe it or time it rather than measure it.
_NOT_MEASURED = ("name", "description", "seconds", "timings", "timings_s")


def _flatten(value: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}.{key}" if prefix else str(key), out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _flatten(item, f"{prefix}[{i}]", out)
    else:
        out[prefix] = value


def _equal(a: Any, b: Any) -> bool:
    """JSON values equal (NaN is written as null, so plain equality; 1 == 1.0, True != 1)."""
    return isinstance(a, bool) == isinstance(b, bool) and a == b


def metric_differences(recorded: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Every measured value that differs between two ``metrics.json`` contents, one line
    each (``detector metric: recorded -> new``); empty when they are identical."""

    def by_name(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for det in data.get("detectors", []):
            flat: dict[str, Any] = {}
            _flatten({k: v for k, v in det.items() if k not in _NOT_MEASURED}, "", flat)
            out[str(det.get("name"))] = flat
        return out

    lines = []
    if not _equal(recorded.get("calibration_hours"), new.get("calibration_hours")):
        lines.append(
            f"calibration_hours: {recorded.get('calibration_hours')!r} -> "
            f"{new.get('calibration_hours')!r}"
        )
    if "rates" in recorded or "rates" in new:  # a curve run: compared rate by rate
        old_rates = {_rate_key(r): r for r in recorded.get("rates", [])}
        new_rates = {_rate_key(r): r for r in new.get("rates", [])}
        for key in [*old_rates, *(k for k in new_rates if k not in old_rates)]:
            if key not in new_rates or key not in old_rates:
                where = "recorded" if key not in new_rates else "new"
                lines.append(f"rate {key}: only in the {where} run")
                continue
            lines += [
                f"rate {key}: {line}"
                for line in _detector_differences(by_name(old_rates[key]), by_name(new_rates[key]))
            ]
        return lines
    return lines + _detector_differences(by_name(recorded), by_name(new))


def _rate_key(entry: Any) -> str:
    rate = entry.get("rate") if isinstance(entry, dict) else None
    return f"{rate:g}" if isinstance(rate, int | float) else repr(rate)


def _detector_differences(
    old: dict[str, dict[str, Any]], cur: dict[str, dict[str, Any]]
) -> list[str]:
    """``detector metric: recorded -> new`` for every flattened metric that differs."""
    lines = []
    for name in [*old, *(n for n in cur if n not in old)]:
        if name not in cur:
            lines.append(f"{name}: only in the recorded run")
            continue
        if name not in old:
            lines.append(f"{name}: only in the new run")
            continue
        for metric in [*old[name], *(m for m in cur[name] if m not in old[name])]:
            a, b = old[name].get(metric, "(absent)"), cur[name].get(metric, "(absent)")
            if not _equal(a, b):
                lines.append(f"{name} {metric}: {a!r} -> {b!r}")
    return lines


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _comparison(recorded_config: Path, new: dict[str, Any]) -> list[str]:
    """The lines that report a rerun (``new``: its metrics as metrics.json holds them)
    against the recorded metrics."""
    recorded = _load_json(recorded_config.parent / "metrics.json")
    if recorded is None:
        return [
            f"rerun of {recorded_config}: no readable metrics.json beside it; nothing to "
            "compare with"
        ]
    diffs = metric_differences(recorded, new)
    if not diffs:
        if "rates" in new:
            n = len(new["rates"][0]["detectors"]) if new["rates"] else 0
            k = len(new["rates"])
            return [
                f"rerun of {recorded_config}: identical ({n} detectors at {k} rates, every metric)"
            ]
        n = len(new.get("detectors", []))
        return [f"rerun of {recorded_config}: identical ({n} detectors, every metric)"]
    return [f"rerun of {recorded_config}: {len(diffs)} difference(s)", *diffs]


# -- the command -----------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    """The command. Ctrl-C raises :class:`~spoofbench.atomic.RunInterrupted`, which tells
    the CLI's one line (:func:`spoofbench.cli.interrupted`) what the run folder holds."""
    from spoofbench.atomic import RunInterrupted
    from spoofbench.runner import run as run_job

    config, recorded = config_from_args(args)
    progress = not args.no_progress and not args.json
    result = run_job(
        config, progress=progress, log=None if args.json else lambda m: print(m, file=sys.stderr)
    )
    try:
        return _report(args, config, recorded, result)
    except KeyboardInterrupt:
        raise RunInterrupted(result.folder, published=True) from None


def _report(args: argparse.Namespace, config: Any, recorded: Path | None, result: Any) -> int:
    """Print the finished run's table (or JSON), its rerun comparison and warnings."""
    from spoofbench.runner import format_report

    comparison = []
    if recorded is not None:
        # Compared as written to metrics.json (NaN as null), without reading it back.
        comparison = _comparison(recorded, json.loads(dumps_json(result.to_json())))
    if args.json:
        data = result.to_json()
        if recorded is not None:
            data["rerun"] = {"of": str(recorded), "report": comparison}
        print(dumps_json(data))
        return 0
    rule = (
        "thresholds"
        if config.threshold_rule == "far"
        else "probabilities at the paper's gamma = 0.5, statistic thresholds"
    )
    print(
        f"spoofbench run: {config.run_name} — {config.episodes} episodes, {rule} "
        f"calibrated to {config.target_far_per_hour:g} false alarm/h on clean driving"
    )
    print(format_report(result))
    # A curve run's detectors share their thresholds and clean twins at every rate, so
    # the first rate's false alarms are every rate's (a bound is never ranked).
    runs = getattr(result, "runs", [result])
    over = [
        d.name
        for d in runs[0].detectors
        if not d.is_bound and not d.false_alarms_per_hour <= result.over_budget_far
    ]
    if over:
        print(
            f"ranked last, over {result.over_budget_far:g} false alarms/h on the clean "
            f"twins: {', '.join(over)}"
        )
    print(f"run folder: {result.folder}")
    for line in comparison:
        print(line)
    errors = dict.fromkeys(d.error for run in runs for d in run.detectors if d.error)
    for error in errors:
        print(f"warning: {error}", file=sys.stderr)
    if result.bound_beaten():
        beaten = ", ".join(
            dict.fromkeys(
                b["detector"] + (f" at rate {b['rate']:g}" if "rate" in b else "")
                for b in result.bound_beaten()
            )
        )
        print(
            f"error: {beaten} beat the bound by more than the sampling error: the bound is "
            f"wrong for this run (exit status {BOUND_BEATEN_EXIT})",
            file=sys.stderr,
        )
        return BOUND_BEATEN_EXIT
    return 0
