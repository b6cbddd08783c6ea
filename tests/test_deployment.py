"""The deployment protocol (docs/learned.md): stream memory equals streaming, the loss and
calibration do what the docs say, a tiny training run is reproducible and yields a
conformant detector, and bad input is refused in one line."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from spoofbench.detectors import make_detector
from spoofbench.detectors.check import check_detector
from spoofbench.detectors.learned import shipped_checkpoint
from spoofbench.errors import ConfigError, DataError
from spoofbench.learned import deployment as dep
from spoofbench.learned.features import INPUT_SPECS
from spoofbench.learned.inference import score_logits
from spoofbench.learned.jobs import TrainedModel, TrainJob
from spoofbench.learned.models import build_model
from spoofbench.runner import score_stack

SPEC = INPUT_SPECS["full"]


def _rows(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, SPEC.n_features))


@pytest.mark.parametrize("arch", ["liquid-ho", "lstm", "gru"])
def test_stream_memory_streamed_row_by_row_equals_the_sequence(arch):
    # A small δ_L keeps liquid-HO's memory long (keep = exp(−δ_L/τ) per row).
    slow = {"delta_l": 0.02} if arch == "liquid-ho" else {}
    model = build_model(arch, SPEC, 10, seed=1, memory="stream", d_h=16, **slow).double().eval()
    x = _rows(250)
    with torch.no_grad():
        batch = model.sequence_logits(torch.from_numpy(x)[None])[0].numpy()
    stream = model.streamer()
    streamed = np.array([stream.step(r) for r in x])
    np.testing.assert_allclose(streamed, batch, atol=1e-10, rtol=0)
    # The state is carried: a row's logit depends on rows far behind it (beyond L = 10).
    y = x.copy()
    y[0] += 5.0
    with torch.no_grad():
        moved = model.sequence_logits(torch.from_numpy(y)[None])[0].numpy()
    assert abs(moved[30] - batch[30]) > 1e-9


@pytest.mark.parametrize("arch", ["liquid-ho", "lstm", "tcn", "transformer", "cfc"])
def test_window_memory_sequence_logits_equal_the_window_path(arch):
    width = {"tcn": "channels", "transformer": "d_model", "cfc": "units"}.get(arch, "d_h")
    model = build_model(arch, SPEC, 10, seed=2, **{width: 16}).double().eval()
    x = _rows(60, seed=3)
    with torch.no_grad():
        seq = model.sequence_logits(torch.from_numpy(x)[None])[0].numpy()
    # Two arithmetic paths (liquid-HO's window path folds its constants): float rounding.
    np.testing.assert_allclose(seq, score_logits(model, x, np.zeros(60, int)), atol=1e-7)


def test_right_padding_changes_no_logit_of_a_real_row():
    model = build_model("liquid-ho", SPEC, 10, seed=4, memory="stream", d_h=8).double()
    x = _rows(40, seed=5)
    with torch.no_grad():
        short = model.sequence_logits(torch.from_numpy(x[:25])[None])[0]
        long = model.sequence_logits(torch.from_numpy(x)[None])[0]
    np.testing.assert_allclose(short.numpy(), long[:25].numpy(), atol=1e-12)


def test_stream_memory_is_refused_where_the_model_cannot_carry_state():
    with pytest.raises(ConfigError, match="tcn cannot carry state across windows"):
        build_model("tcn", SPEC, 10, memory="stream")
    with pytest.raises(ConfigError, match="unknown memory 'forever'"):
        build_model("lstm", SPEC, 10, memory="forever")


def _batch(logits: list[list[float]], weight, attacked, clean):
    n = max(map(len, logits))
    z = torch.full((len(logits), n), 0.0, dtype=torch.float64)
    mask = torch.zeros(len(logits), n, dtype=torch.bool)
    for i, row in enumerate(logits):
        z[i, : len(row)] = torch.tensor(row)
        mask[i, : len(row)] = True
    w = torch.tensor(weight, dtype=torch.float64)
    att = torch.tensor(attacked)
    return z, (None, w, att, mask, torch.tensor(clean))


def test_the_loss_pushes_the_largest_clean_logit_down_and_ignores_undetectable_rows():
    # Drive 0 clean (4 rows); drive 1 attacked from row 1 with weights 0, 0.5, 1.
    z, batch = _batch(
        [[0.0, 3.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]],
        [[0, 0, 0, 0], [0, 0, 0.5, 1.0]],
        [[False] * 4, [False, True, True, True]],
        [True, False],
    )
    z.requires_grad_(True)
    dep.loss(z, batch).backward()
    grad = z.grad.numpy()
    sig = 1 / (1 + math.exp(-3.0))
    n_neg = 5  # four clean rows and the attacked drive's pre-onset row
    # The peak clean row: its per-row term plus the whole quiet term.
    assert grad[0, 1] == pytest.approx(sig / n_neg + dep.QUIET_WEIGHT * sig)
    assert grad[0, 0] == pytest.approx(0.5 / n_neg)  # an ordinary clean row: σ(0)/N
    assert grad[1, 1] == 0.0  # attacked, offset still 0: not demanded either way
    assert grad[1, 2] == pytest.approx(-0.5 * 0.5 / 1.5)  # w · (σ(0) − 1) / Σw
    assert grad[1, 3] == pytest.approx(-1.0 * 0.5 / 1.5)


def test_platt_recovers_a_known_calibration():
    rng = np.random.default_rng(0)
    z = rng.normal(size=40_000)
    y = (rng.random(z.size) < 1 / (1 + np.exp(-(2.0 * z - 1.0)))).astype(float)
    scale, shift = dep.platt(z, y, np.ones_like(z))
    assert scale == pytest.approx(2.0, abs=0.08)
    assert shift == pytest.approx(-1.0, abs=0.05)
    with pytest.raises(DataError, match="do not rank attacked rows above clean ones"):
        dep.platt(z, 1.0 - y, np.ones_like(z))
    # Separable rows: the plain fit's scale would grow without end; Platt's smoothed
    # targets keep it finite and modest.
    scale, shift = dep.platt(z, (z > 0).astype(float), np.ones_like(z))
    assert 1.0 < scale < 1000.0 and abs(shift) < 1.0


# -- a tiny end-to-end run -------------------------------------------------------------------
PER_HOUR = 20.0  # the tiny run's clean validation hours resolve 20 FA/h, not 1


@pytest.fixture(scope="module")
def tiny(highway_short, cache_dir):
    # An easy mixture (fast ramps) so that a few epochs on 20 s drives learn something.
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(dep, "RATE_GRID", {"ramp": (1.0, 2.0)})
        data = dep.deployment_data(highway_short, episodes=3, val_episodes=2, cache_dir=cache_dir)
    job = TrainJob("liquid-ho", protocol="deployment", env=str(highway_short), hidden=8)

    def train():
        normalizer, scaler = dep.fit_statistics(data, job.spec)
        model = build_model("liquid-ho", job.spec, 10, seed=0, **job.hparams())
        result = dep.fit_deployment(
            model, data, normalizer, scaler, epochs=4, progress=False, per_hour=PER_HOUR
        )
        return TrainedModel(job, model, normalizer, scaler, data.rate_hz, result, data.info)

    return data, train(), train


def test_the_data_hold_hours_of_clean_driving_per_attacked_one(tiny):
    data, _, _ = tiny
    attacked = sum(int(ep.labels.sum()) for ep in data.train)
    clean = sum(len(ep) for ep in data.train) - attacked
    assert clean >= 3 * attacked
    assert len(data.val_attacked) == len(data.val_twins) == 2 * dep.ATTACKED_PER_SEED
    assert len(data.val_clean) == 2 * dep.VAL_CLEAN_PER_SEED
    # The drawn attacks are kept beside their drives (for other detectability rules).
    assert [a is None for a in data.train_attacks] == [not ep.labels.any() for ep in data.train]
    assert len(data.val_attacks) == len(data.val_attacked) and all(data.val_attacks)
    for ep, attack in zip(data.val_attacked, data.val_attacks, strict=True):
        # The episode's record adds what applying resolved (the direction at the onset).
        drawn = {k: v for k, v in attack.describe().items() if v is not None}
        assert drawn.items() <= ep.meta["attack"].items()
    for ep in data.train:
        w = dep.detectability(ep)
        norm = np.hypot(ep.frame["offset_e"], ep.frame["offset_n"]).to_numpy()
        np.testing.assert_allclose(
            w, np.where(ep.labels == 1, np.minimum(1, norm / dep.DETECTABLE_OFFSET_M), 0)
        )


def test_the_kept_epoch_is_the_best_by_validation_delay_and_training_is_reproducible(tiny):
    _, trained, train = tiny
    r = trained.result
    delays = [h["censored_delay_s"] for h in r.history]
    assert r.best_epoch == 1 + int(np.argmin(delays))
    assert r.best["censored_delay_s"] == min(delays)
    assert r.calibration["scale"] > 0
    again = train()
    for key, value in trained.model.state_dict().items():
        assert torch.equal(value, again.model.state_dict()[key]), key
    assert again.result.calibration == r.calibration


def test_a_deployment_checkpoint_is_a_conformant_detector(tiny, tmp_path, highway_short):
    data, trained, _ = tiny
    path = trained.save(tmp_path / "dep.safetensors")
    clean = [ep.observations() for ep in data.val_clean[:4]]
    det = make_detector("liquid-ho", checkpoint=str(path)).fit(clean)
    assert det.score_kind == "statistic" and det.checkpoint_.protocol == "deployment"
    eps = [*data.val_attacked[:2], data.val_twins[0]]
    tables = [ep.observations() for ep in eps]
    many = det.score_many(tables)
    for ep, table, scores in zip(eps, tables, many, strict=True):
        # Segments stepped together round like one alone to ~1e-15 (a batched GEMM's
        # blocking depends on the batch size; docs/learned.md, 'Scoring').
        np.testing.assert_allclose(scores, det.score_batch(table), atol=1e-12, rtol=0)
        streamed = score_stack(ep, [det])[0][det.info_key]
        np.testing.assert_allclose(streamed, scores, atol=1e-9, rtol=0)
    report = check_detector(
        "liquid-ho", episodes=eps, fit_on=clean, max_step_us=None, checkpoint=str(path)
    )
    assert report.passed, str(report)


def test_a_checkpoint_of_the_other_protocol_is_refused_unless_allowed(tiny):
    data, _, _ = tiny
    clean = [ep.observations() for ep in data.val_clean[:2]]
    paper = str(shipped_checkpoint("liquid-ho", "full", 10.0))
    with pytest.raises(ConfigError, match="trained under the paper protocol, not deployment"):
        make_detector("liquid-ho", checkpoint=paper).fit(clean)
    det = make_detector("liquid-ho", checkpoint=paper, allow_mismatch=True).fit(clean)
    assert det.checkpoint_.protocol == "paper"


def test_bad_protocol_options_are_one_line_errors(tiny):
    data, _, _ = tiny
    with pytest.raises(ConfigError, match=r"unknown protocol 'nope' \(--protocol\)"):
        TrainJob("liquid-ho", protocol="nope")
    with pytest.raises(ConfigError, match="--attacked-per-seed is the paper protocol's"):
        TrainJob("lstm", protocol="deployment", attacked_per_seed=2)
    with pytest.raises(ConfigError, match="--memory stream is the deployment protocol's"):
        TrainJob("lstm", memory="stream")
    with pytest.raises(ConfigError, match="snapshot-rf classifies one frame and carries no"):
        TrainJob("snapshot-rf", protocol="deployment", memory="window")
    job = TrainJob("gru", protocol="deployment", hidden=4)
    model = build_model("gru", job.spec, 10, **job.hparams())
    normalizer, scaler = dep.fit_statistics(data, job.spec)
    with pytest.raises(DataError, match=r"h cannot resolve 1 false alarm\(s\) per hour") as err:
        dep.fit_deployment(model, data, normalizer, scaler, epochs=1, progress=False)
    assert "\n" not in str(err.value) and "--val-episodes >=" in str(err.value)


@pytest.mark.filterwarnings("ignore:Stochastic Optimizer")  # a 30-iteration MLP, on purpose
@pytest.mark.parametrize("kind", ["rf", "mlp"])
def test_a_snapshot_classifier_under_the_deployment_protocol_reports_a_calibrated_logit(tiny, kind):
    from spoofbench.detectors.learned import TrainedSnapshot, snapshot_detector
    from spoofbench.learned.baselines import LOGIT_LIMIT

    data, _, _ = tiny
    job = TrainJob(f"snapshot-{kind}", protocol="deployment", env="highway")
    assert "memory" not in job.hparams()

    def train():
        normalizer, scaler = dep.fit_statistics(data, job.spec)
        classifier = build_model(job.arch, job.spec, job.window, seed=0, **job.hparams())
        params = {"n_estimators": 20} if kind == "rf" else {"max_iter": 30}
        classifier.params.update(params)
        result = dep.fit_deployment_snapshot(
            classifier, data, normalizer, scaler, per_hour=PER_HOUR
        )
        return classifier, normalizer, scaler, result

    classifier, normalizer, scaler, result = train()
    # Attacked rows with no offset yet are neither class; every other row is a sample.
    # One row per SNAPSHOT_ROW_SPACING_S of each segment is a sample, unless it is an
    # attacked row with no offset yet (neither class).
    from spoofbench.episode import segment_slices

    stride = round(dep.SNAPSHOT_ROW_SPACING_S * data.rate_hz)
    assert stride == 10
    expected = 0
    for ep in data.train:
        undemanded = (ep.labels == 1) & (dep.detectability(ep) == 0)
        for _, sl in segment_slices(ep.frame["segment"].to_numpy()):
            expected += int((~undemanded[sl][::stride]).sum())
    assert result.n_train_rows == expected
    assert result.calibration["scale"] > 0 and result.best_epoch == result.epochs_run == 1
    assert train()[3].calibration == result.calibration  # seeded: the same fit again
    calibration = (result.calibration["scale"], result.calibration["shift"])
    trained = TrainedSnapshot(classifier, normalizer, scaler, data.rate_hz, calibration=calibration)
    cls = snapshot_detector(f"snapshot-{kind}-dep", trained)
    assert cls.score_kind == "statistic" and trained.protocol == "deployment"
    clean = [ep.observations() for ep in data.val_clean[:4]]
    ep = data.val_attacked[0]
    det = cls().fit(clean)
    scores = det.score_batch(ep.observations())
    raw = dep.ModelScorer(classifier, normalizer, job.spec, scaler).score_batch(ep.observations())
    assert np.all(np.abs(raw) <= LOGIT_LIMIT + 1e-9) and np.isfinite(raw).all()
    np.testing.assert_allclose(scores, calibration[0] * raw + calibration[1], rtol=0, atol=1e-12)
    streamed = score_stack(ep, [det])[0][det.info_key]
    np.testing.assert_allclose(streamed, scores, atol=1e-9, rtol=0)
    report = check_detector(cls, episodes=[ep, data.val_twins[0]], fit_on=clean, max_step_us=None)
    assert report.passed, str(report)
