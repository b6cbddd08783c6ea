"""Options shared by several subcommands, with value checks that give one-line errors."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from spoofbench.errors import ConfigError

if TYPE_CHECKING:  # the attacks load pandas: imported where an attack is made, not for --help
    from spoofbench.attacks import Attack


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def nonnegative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def fraction(text: str) -> float:
    value = finite_float(text)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 1)")
    return value


def _range_of(parse: Any, text: str, example: str) -> float | list[float]:
    """One number, or ``LOW,HIGH`` (an onset drawn per episode in that range)."""
    parts = text.split(",")
    if len(parts) == 1:
        return parse(text)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not one number or a range LOW,HIGH (e.g. {example})"
        )
    low, high = (parse(p.strip()) for p in parts)
    if low > high:
        raise argparse.ArgumentTypeError(f"{text!r}: LOW must be <= HIGH (e.g. {example})")
    return [low, high]


def onset_seconds(text: str) -> float | list[float]:
    """``--onset``: seconds >= 0, or a range ``LOW,HIGH`` drawn from per episode."""
    return _range_of(nonnegative_float, text, "--onset 20,40")


def onset_fraction(text: str) -> float | list[float]:
    """``--onset-fraction``: a fraction in [0, 1), or a range ``LOW,HIGH``."""
    return _range_of(fraction, text, "--onset-fraction 0.2,0.5")


class _RetiredFlag(argparse.Action):
    """A replaced option: one line saying what replaced it."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        self.replacement = kwargs.pop("replacement")
        super().__init__(option_strings, dest, nargs=0, help=argparse.SUPPRESS)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        parser.error(f"{option_string} was replaced by {self.replacement}")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def add_scenario_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--env",
        default="highway",
        metavar="SCENARIO",
        help="scenario name from envs/ or a path to a .toml spec (default: highway)",
    )
    parser.add_argument(
        "--profile",
        default=None,
        help="sensor profile: consumer, automotive, rtk, av-gps-rover (default: the scenario's)",
    )
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="traffic and sensor seed (default: 0)"
    )
    add_cache_dir_option(parser)


def add_cache_dir_option(parser: argparse._ActionsContainer) -> None:
    """``--cache-dir``, spelled the same by every command that builds episodes."""
    parser.add_argument(
        "--cache-dir",
        default=None,
        help="trajectory cache folder (default: $SPOOFBENCH_CACHE or the per-user cache)",
    )


def add_data_dir_option(parser: argparse._ActionsContainer, note: str = "") -> None:
    """``--data-dir``, spelled the same by every command that reads AV-GPS."""
    parser.add_argument(
        "--data-dir",
        default=None,
        metavar="DIR",
        help="spoofbench data folder holding av-gps/ (default: "
        f"$SPOOFBENCH_DATA or the per-user data folder){note}",
    )


def add_attack_options(
    parser: argparse.ArgumentParser,
    *,
    default: str | None,
    rate_type: Callable[[str], Any] | None = None,
    rate_metavar: str | None = None,
    rate_help: str = "attack rate: m/s (ramp, meander), m/s^2 (drift), m (step)",
) -> None:
    """The attack options every command shares; ``run`` passes its own ``--rate`` parser
    (a list of rates) and help."""
    group = parser.add_argument_group("attack")
    group.add_argument(
        "--attack",
        default=default,
        help="attack preset from attacks/, a family (ramp, drift, meander, "
        "step), a registered plugin, or a .toml path"
        + (f" (default: {default})" if default else " (default: none)"),
    )
    group.add_argument(
        "--rate",
        type=rate_type or positive_float,
        default=None,
        metavar=rate_metavar,
        help=rate_help,
    )
    onset = group.add_mutually_exclusive_group()
    onset.add_argument(
        "--onset",
        type=onset_seconds,
        default=None,
        metavar="SECONDS",
        help="attack onset in seconds from the episode start, or a range LOW,HIGH "
        "(e.g. 20,40) drawn from per episode",
    )
    onset.add_argument(
        "--onset-fraction",
        type=onset_fraction,
        default=None,
        metavar="F",
        help="attack onset as a fraction of the episode duration, or a range LOW,HIGH "
        "(e.g. 0.2,0.5) drawn from per episode",
    )
    group.add_argument(
        "--direction",
        default=None,
        help="lateral (default), longitudinal, bearing, random, along-lane, lane-following",
    )
    group.add_argument(
        "--bearing",
        type=finite_float,
        default=None,
        metavar="DEG",
        help="bearing in degrees clockwise from north (with --direction bearing)",
    )
    group.add_argument(
        "--cap",
        type=nonnegative_float,
        default=None,
        metavar="M",
        help="maximum offset magnitude in metres",
    )
    group.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help="attack duration in seconds (default: until the end)",
    )
    group.add_argument(
        "--quality",
        default=None,
        choices=("nominal", "loss-of-lock"),
        help="what the spoofed receiver reports as HDOP/satellites",
    )
    group.add_argument(
        "--velocity",
        default=None,
        choices=("consistent", "truthful"),
        help="the spoofed GNSS velocity/course: consistent (default: follows the fake "
        "track, as a signal-level spoofer's Doppler does) or truthful (the naive spoofer)",
    )
    group.add_argument(
        "--consistent-velocity",
        action=_RetiredFlag,
        replacement="--velocity consistent|truthful (consistent is now the default)",
    )


def attack_options(args: argparse.Namespace) -> dict[str, Any]:
    """The attack overrides the user gave (unset ones are left to the preset)."""
    return {
        "rate": args.rate,
        "onset_s": args.onset,
        "onset_fraction": args.onset_fraction,
        "direction": args.direction,
        "bearing_deg": args.bearing,
        "cap": args.cap,
        "duration_s": args.duration,
        "quality": args.quality,
        "velocity": args.velocity,
    }


def attack_from_args(args: argparse.Namespace) -> Attack | None:
    if args.attack is None:
        return None
    from spoofbench.attacks import make_attack

    return make_attack(args.attack, **attack_options(args))


# -- plugins and parameters ------------------------------------------------------------------
class _PluginAction(argparse.Action):
    """``--plugin``: import at parse time, so what the plugin registers is known to every
    later check of the command (``--detector``, ``--param``, ``--attack``)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        from spoofbench.run_config import load_plugins

        try:
            loaded = load_plugins([str(values)])
        except ConfigError as exc:
            parser.error(str(exc))
        items = list(getattr(namespace, self.dest, None) or [])
        setattr(namespace, self.dest, [*items, *loaded])


def add_plugin_option(parser: argparse._ActionsContainer) -> None:
    """``--plugin MODULE_OR_FILE.py``, spelled the same by every command that takes a
    detector or attack name."""
    parser.add_argument(
        "--plugin",
        action=_PluginAction,
        default=[],
        metavar="MODULE_OR_FILE.py",
        help="import this module or script first, so the detectors and attacks it "
        "registers (register_detector / register_attack) are known; repeatable. "
        "Installed packages declaring the 'spoofbench.detectors' or 'spoofbench.attacks' "
        "entry points need no --plugin",
    )


def parse_value(text: str) -> Any:
    """A parameter value as the user means it: JSON when it parses (``0.5``, ``3``,
    ``true``, ``null``, ``"x"``, ``[1, 2]``), else the text itself (``lateral``)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def named_param(text: str) -> tuple[str, str, Any]:
    """``NAME.KEY=VALUE`` → ``(name, key, value)``; NAME may itself contain dots."""
    target, sep, value = text.partition("=")
    name, dot, key = target.strip().rpartition(".")
    if not sep or not dot or not name or not key:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not NAME.KEY=VALUE (e.g. cusum.k=0.5 or meander.period_s=20)"
        )
    return name, key, parse_value(value.strip())


def detector_param(text: str) -> tuple[str, Any]:
    """``KEY=VALUE``; VALUE as :func:`~spoofbench.commands.common.parse_value` reads it."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. rate=0.5)")
    return key.strip(), parse_value(value.strip())


def add_detector_param_option(parser: argparse.ArgumentParser, *, example: str) -> None:
    """``--param/-p KEY=VALUE`` for commands about one detector (``check``, ``leaderboard
    submit``); ``run`` names the detector in its own ``--param NAME.KEY=VALUE``."""
    parser.add_argument(
        "--param",
        "-p",
        type=detector_param,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"detector parameter, repeatable (e.g. -p {example})",
    )
