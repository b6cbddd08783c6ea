"""Per-frame inputs of the learned detectors: the evidence vector e_t and its three streams.

The paper (Eq. 8) builds one complete evidence vector per frame,
``e_t = [η^(0), ‖η^(0)‖, η^(1), ‖η^(1)‖, η^(2), ‖η^(2)‖, χ_t]``, and gives each liquid
encoder its own slice ``ξ^(k) = [η^(k), ‖η^(k)‖, χ^(k)]`` (Eq. 9; χ^(2) is empty). An
:class:`InputSpec` names the columns of each slice; the feature matrix holds every named
column once (a cue that feeds two streams is one column), so the sequence baselines see
exactly e_t and liquid-HO picks its three streams out of it.

Context cues (our choice; the paper leaves χ open):

- χ^(0), cues about the residual *level*: ``r_norm`` (the raw residual norm in metres,
  which the whitening hides), ``acc_norm`` (the absolute-consistency cue of
  docs/avgps-facts.md, 'The absolute-consistency cue': a leaky per-segment sum of η
  that keeps a jumped or frozen fix visible after the
  jump), ``gnss_disp`` and ``motion_disp`` (the two displacement norms: a frozen fix has
  zero GNSS displacement while the car moves), ``speed``; and, except in the
  quality-blind variants, ``hdop``, ``sats`` and ``avail0``.
- χ^(1), cues about how fast the residual *changes*: ``abs_yaw_rate`` (a heading error
  turns into a changing lateral residual in curves), ``abs_accel_long`` (a wheel-speed
  scale error changes the residual when the speed changes); and, except in the
  quality-blind variants, ``avail1``.

The availability flags follow ``gnss_valid`` and are left out of the quality-blind
variants because a data loader may derive validity from the receiver's fix quality.

Presets (:data:`INPUT_SPECS`): ``full``; ``blind`` (no HDOP, satellite or validity cue);
the paper's nested ablations ``aux-only`` (context only: no η^(k) nor its norm in any
stream), ``level-only`` (adds η^(0)), ``level+first`` (adds η^(1); the full model adds
η^(2)), each also as ``…-blind``; ``eta-only`` (η^(k) and norms, no χ: the authors'
public code); ``behaviour`` / ``behaviour-blind``: GPS-IDS-style per-frame vehicle
behaviour for the snapshot classifiers; ``velocity`` / ``velocity-blind``: ``full`` /
``blind`` with the velocity cues in χ^(1): ``vel_res_e``, ``vel_res_n``, ``vel_res_norm``
(the receiver's reported velocity minus the wheels' speed along the heading) and
``dop_acc_e``, ``dop_acc_n``, ``dop_acc_norm`` (a leaky sum of the GNSS position's change
minus the Doppler velocity's, :func:`spoofbench.evidence.doppler_features`), for data
that record the receiver's velocity (synthetic episodes; AV-GPS does not).

The scaler standardises each column with mean and standard deviation estimated on
training rows; it is stored in checkpoints so that inference uses the training statistics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.episode import OPTIONAL_OBS_COLUMNS
from spoofbench.errors import ConfigError, DataError
from spoofbench.evidence import (
    DOPPLER_FEATURES,
    FEATURES,
    DopplerStream,
    EvidenceStream,
    ResidualNormalizer,
    compute_evidence,
    doppler_features,
)


def _velocity_residual(axis: int) -> Callable[..., Any]:
    """East (0) or north (1) component of the receiver's velocity (``gnss_speed`` along
    ``gnss_course``) minus the onboard one (wheel ``speed`` along ``heading``); 0 without
    a fix or a reported velocity, like the availability flags' missing evidence."""
    trig = (np.cos, np.sin)[axis]

    def residual(gnss_speed, gnss_course, speed, heading, valid):
        value = gnss_speed * trig(gnss_course) - speed * trig(heading)
        return np.where((valid > 0.5) & np.isfinite(value), value, 0.0)

    return residual


_VEL_RES_E, _VEL_RES_N = _velocity_residual(0), _velocity_residual(1)


def _velocity_residual_norm(gnss_speed, gnss_course, speed, heading, valid):
    args = (gnss_speed, gnss_course, speed, heading, valid)
    return np.hypot(_VEL_RES_E(*args), _VEL_RES_N(*args))


_VELOCITY_SOURCES = ("gnss_speed", "gnss_course", "speed", "heading", "gnss_valid")
#: Columns computed from the observation table itself: name → (observation columns, map
#: of their values). One definition serves the batch path (arrays) and the streaming
#: path (scalars).
OBS_FEATURES: dict[str, tuple[tuple[str, ...], Callable[..., Any]]] = {
    "speed": (("speed",), lambda v: v),
    "yaw_rate": (("yaw_rate",), lambda v: v),
    "abs_yaw_rate": (("yaw_rate",), np.abs),
    "accel_long": (("accel_long",), lambda v: v),
    "abs_accel_long": (("accel_long",), np.abs),
    "accel_lat": (("accel_lat",), lambda v: v),
    "steering": (("steering",), lambda v: v),
    "hdop": (("gnss_hdop",), lambda v: v),
    "sats": (("gnss_sats",), lambda v: v),
    # The velocity cue (docs/learned.md, 'The velocity cues'): a spoofer whose velocity is
    # consistent with its offset steps the receiver's velocity away from the wheels'.
    "vel_res_e": (_VELOCITY_SOURCES, _VEL_RES_E),
    "vel_res_n": (_VELOCITY_SOURCES, _VEL_RES_N),
    "vel_res_norm": (_VELOCITY_SOURCES, _velocity_residual_norm),
}
#: Every column name an :class:`InputSpec` may use.
KNOWN_COLUMNS: tuple[str, ...] = (*FEATURES, *OBS_FEATURES, *DOPPLER_FEATURES)
#: Columns that reveal the receiver's own quality report (excluded by the blind track).
QUALITY_COLUMNS: frozenset[str] = frozenset({"hdop", "sats", "avail0", "avail1", "avail2"})


@dataclass(frozen=True)
class InputSpec:
    """Which columns feed ξ^(0), ξ^(1) and ξ^(2); ``columns`` is their ordered union."""

    name: str
    streams: tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]

    def __post_init__(self) -> None:
        if len(self.streams) != 3:
            raise ConfigError(f"input spec {self.name!r}: give exactly three streams")
        unknown = [c for s in self.streams for c in s if c not in KNOWN_COLUMNS]
        if unknown:
            raise ConfigError(
                f"input spec {self.name!r}: unknown column(s) "
                f"{', '.join(unknown)}; known: {', '.join(KNOWN_COLUMNS)}"
            )
        if not self.columns:
            raise ConfigError(f"input spec {self.name!r} selects no column")

    @property
    def columns(self) -> tuple[str, ...]:
        """Every column once, in first-use order: the per-frame feature vector e_t."""
        return tuple(dict.fromkeys(c for s in self.streams for c in s))

    @property
    def n_features(self) -> int:
        return len(self.columns)

    def stream_indices(self) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        """Positions of each stream's columns inside :attr:`columns`."""
        pos = {c: i for i, c in enumerate(self.columns)}
        return tuple(tuple(pos[c] for c in s) for s in self.streams)  # type: ignore[return-value]

    @property
    def doppler(self) -> bool:
        """Whether a column is the Doppler cue (computed only for such a set)."""
        return any(c in DOPPLER_FEATURES for c in self.columns)

    @property
    def quality_blind(self) -> bool:
        return not QUALITY_COLUMNS.intersection(self.columns)

    @property
    def uses(self) -> tuple[str, ...]:
        """Observation columns read (for the quality-blind track's audit)."""
        used = {"t", "segment", "gnss_e", "gnss_n", "gnss_valid", "speed", "heading"}
        used.update(src for c in self.columns if c in OBS_FEATURES for src in OBS_FEATURES[c][0])
        if self.doppler:
            used.update(("gnss_speed", "gnss_course"))
        return tuple(sorted(used))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "streams": [list(s) for s in self.streams]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> InputSpec:
        try:
            streams = tuple(tuple(str(c) for c in s) for s in data["streams"])
            return cls(str(data["name"]), streams)  # type: ignore[arg-type]
        except (KeyError, TypeError) as exc:
            raise DataError(f"malformed input spec {dict(data)!r}: {exc}") from None


_ETA = tuple(tuple(f"eta{k}_{p}" for p in ("e", "n", "norm")) for k in range(3))
_CHI0 = ("r_norm", "acc_norm", "gnss_disp", "motion_disp", "speed")
_CHI0_QUALITY = ("hdop", "sats", "avail0")
_CHI1 = ("abs_yaw_rate", "abs_accel_long")
_CHI1_QUALITY = ("avail1",)
_BEHAVIOUR = (
    "speed",
    "yaw_rate",
    "accel_long",
    "accel_lat",
    "steering",
    "gnss_disp",
    "motion_disp",
    "r_norm",
)


def _nested(name: str, orders: int, blind: bool) -> InputSpec:
    """The paper's nested variants: context always, η^(k) for k < ``orders``."""
    chi0 = _CHI0 if blind else _CHI0 + _CHI0_QUALITY
    chi1 = _CHI1 if blind else _CHI1 + _CHI1_QUALITY
    eta = [_ETA[k] if k < orders else () for k in range(3)]
    return InputSpec(name, (eta[0] + chi0, eta[1] + chi1, eta[2]))


_VELOCITY = ("vel_res_e", "vel_res_n", "vel_res_norm", *DOPPLER_FEATURES)


def _with_velocity(name: str, base: InputSpec) -> InputSpec:
    """``base`` with the velocity cues in χ^(1): the receiver's velocity against the
    wheels' (a consistent spoofer steps it) and against the receiver's own positions (the
    Doppler cue: a truthful spoofer's positions drift from it) say how fast the fix is
    being pulled, the rate-of-change stream's business."""
    s0, s1, s2 = base.streams
    return InputSpec(name, (s0, s1 + _VELOCITY, s2))


INPUT_SPECS: dict[str, InputSpec] = {
    "full": _nested("full", 3, blind=False),
    "blind": _nested("blind", 3, blind=True),
    "eta-only": InputSpec("eta-only", _ETA),
    "behaviour": InputSpec("behaviour", (_BEHAVIOUR + ("hdop", "sats"), (), ())),
    "behaviour-blind": InputSpec("behaviour-blind", (_BEHAVIOUR, (), ())),
}
INPUT_SPECS["velocity"] = _with_velocity("velocity", INPUT_SPECS["full"])
INPUT_SPECS["velocity-blind"] = _with_velocity("velocity-blind", INPUT_SPECS["blind"])
for _name, _orders in (("aux-only", 0), ("level-only", 1), ("level+first", 2)):
    INPUT_SPECS[_name] = _nested(_name, _orders, blind=False)
    INPUT_SPECS[f"{_name}-blind"] = _nested(f"{_name}-blind", _orders, blind=True)


def get_input_spec(name: str | InputSpec) -> InputSpec:
    if isinstance(name, InputSpec):
        return name
    try:
        return INPUT_SPECS[name]
    except KeyError:
        raise ConfigError(
            f"unknown input set {name!r}; known: {', '.join(sorted(INPUT_SPECS))}"
        ) from None


def _column(obs: pd.DataFrame, name: str) -> np.ndarray:
    """An observation column as floats; an optional one the data do not record (AV-GPS
    has no receiver velocity) is all NaN, i.e. no evidence, as streaming reads it."""
    if name not in obs and name in OPTIONAL_OBS_COLUMNS:
        return np.full(len(obs), math.nan)
    return obs[name].to_numpy(dtype=float)


def build_features(
    obs: pd.DataFrame, normalizer: ResidualNormalizer, spec: InputSpec
) -> np.ndarray:
    """The ``(n, spec.n_features)`` float32 matrix of one observation table (batch path)."""
    evidence = compute_evidence(obs, normalizer)
    doppler = doppler_features(obs) if spec.doppler else None
    out = np.empty((len(obs), spec.n_features), dtype=np.float32)
    for j, col in enumerate(spec.columns):
        if col in OBS_FEATURES:
            sources, fn = OBS_FEATURES[col]
            out[:, j] = fn(*(_column(obs, c) for c in sources))
        elif col in DOPPLER_FEATURES:
            out[:, j] = doppler[:, DOPPLER_FEATURES.index(col)]
        else:
            out[:, j] = evidence[:, FEATURES.index(col)]
    return out


class FeatureStream:
    """Streaming twin of :func:`build_features`: one observation frame in, one row out."""

    def __init__(self, normalizer: ResidualNormalizer, spec: InputSpec) -> None:
        self.spec = spec
        self._evidence = EvidenceStream(normalizer)
        self._doppler = DopplerStream() if spec.doppler else None
        self._plan = [
            (
                col in OBS_FEATURES,
                OBS_FEATURES.get(col),
                FEATURES.index(col) if col in FEATURES else -1,
                DOPPLER_FEATURES.index(col) if col in DOPPLER_FEATURES else -1,
            )
            for col in spec.columns
        ]

    def reset(self) -> None:
        self._evidence.reset()
        if self._doppler is not None:
            self._doppler.reset()

    def update(self, frame: Mapping[str, float]) -> np.ndarray:
        evidence = self._evidence.update(frame)
        doppler = self._doppler.update(frame) if self._doppler is not None else None
        row = np.empty(self.spec.n_features, dtype=np.float32)
        for j, (from_obs, obs_feature, k, d) in enumerate(self._plan):
            if from_obs:
                sources, fn = obs_feature
                row[j] = fn(*(float(frame.get(c, math.nan)) for c in sources))
            elif d >= 0:
                row[j] = doppler[d]
            else:
                row[j] = evidence[k]
        return row


@dataclass
class FeatureScaler:
    """Per-column standardisation learned on training rows (scikit-learn style)."""

    mean_: np.ndarray | None = field(default=None, repr=False)
    scale_: np.ndarray | None = field(default=None, repr=False)

    def fit(self, rows: np.ndarray | Sequence[np.ndarray]) -> FeatureScaler:
        data = np.concatenate(list(rows)) if isinstance(rows, list | tuple) else rows
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or len(data) == 0:
            raise DataError("cannot fit the feature scaler: no training rows")
        if not np.isfinite(data).all():
            bad = int(np.flatnonzero(~np.isfinite(data).all(axis=1))[0])
            raise DataError(f"feature row {bad} is not finite; check the episode's columns")
        std = data.std(axis=0)
        self.mean_ = data.mean(axis=0)
        self.scale_ = np.where(std > 1e-12, std, 1.0)
        return self

    def transform(self, rows: np.ndarray) -> np.ndarray:
        if self.mean_ is None or self.scale_ is None:
            raise DataError("FeatureScaler is not fitted; call fit() on training rows")
        if rows.shape[-1] != len(self.mean_):
            raise DataError(
                f"feature rows have {rows.shape[-1]} columns, the scaler "
                f"{len(self.mean_)}; use the input set it was fitted on"
            )
        return ((rows - self.mean_) / self.scale_).astype(np.float32)

    def to_dict(self) -> dict[str, list[float]]:
        if self.mean_ is None or self.scale_ is None:
            raise DataError("FeatureScaler is not fitted; nothing to store")
        return {"mean": self.mean_.tolist(), "scale": self.scale_.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Sequence[float]]) -> FeatureScaler:
        return cls(np.asarray(data["mean"], dtype=float), np.asarray(data["scale"], dtype=float))
