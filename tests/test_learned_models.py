"""liquid-HO against the paper's equations, and streaming = batch for every learned model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from spoofbench.errors import ConfigError, DataError
from spoofbench.learned import liquid_ho
from spoofbench.learned.features import INPUT_SPECS, FeatureScaler
from spoofbench.learned.inference import StreamingScorer, score_rows
from spoofbench.learned.liquid_ho import LiquidHO
from spoofbench.learned.models import architectures, build_model
from spoofbench.learned.windows import Windows


def reference(model: LiquidHO, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eqs. 11–15 one equation at a time: per stream, per position, coupling everywhere."""
    batch, length, _ = x.shape
    states = []
    for k, enc in enumerate(model.encoders):
        xi = x[..., list(model.spec.stream_indices()[k])]
        h = torch.zeros(batch, model.d_h, dtype=x.dtype)
        seq = []
        for pos in range(length):
            tau = model.tau_min + F.softplus(xi[:, pos] @ enc.A_xi.T + h @ enc.A_h.T + enc.b_tau)
            lam = 1.0 - torch.exp(-model.delta_l / tau)
            cand = torch.tanh(xi[:, pos] @ enc.W_xi.T + h @ enc.W_h.T + enc.b_h)
            h = (1.0 - lam) * h + lam * cand
            seq.append(h)
        states.append(torch.stack(seq, dim=1))
    hb0 = states[0]
    hb1 = torch.tanh(model.coupling1(torch.cat([states[1], hb0], dim=-1)))
    hb2 = torch.tanh(model.coupling2(torch.cat([states[2], hb1], dim=-1)))
    f = torch.tanh(model.fusion(torch.cat([hb0, hb1, hb2], dim=-1)))
    return model.readout(f[:, -1])[:, 0], f


@pytest.mark.parametrize(
    ("inputs", "options"),
    [
        ("full", {}),
        ("aux-only", {"tau_min": 0.05, "delta_l": 0.5}),  # an empty ξ^(2) stream
        ("eta-only", {"d_h": 32, "d_f": 16, "tau_min": 1.0}),
    ],
)
def test_fused_liquid_ho_equals_the_per_equation_reference(inputs, options):
    spec = INPUT_SPECS[inputs]
    model = build_model("liquid-ho", spec, 10, seed=3, **options).double()
    x = (
        torch.randn(
            33, 10, spec.n_features, dtype=torch.float64, generator=torch.Generator().manual_seed(1)
        )
        * 2.0
    )
    with torch.no_grad():
        logit, seq = reference(model, x)
        assert (model(x) - logit).abs().max() < 1e-6
        assert (model.fused_sequence(x) - seq).abs().max() < 1e-6
    logit_grad = model(x)  # the autograd path agrees too
    assert (logit_grad - logit).abs().max() < 1e-6
    model32 = model.float()
    with torch.no_grad():
        assert (model32(x.float()).double() - logit).abs().max() < 1e-5


def test_fast_path_routes_windows_that_could_overflow_to_the_reference(monkeypatch):
    """Huge inputs push τ's pre-activation past float32's exp range: those windows, and
    only those, take the reference path and still match the equations."""
    spec = INPUT_SPECS["full"]
    model = build_model("liquid-ho", spec, 10, seed=5).double()
    x = torch.randn(
        40, 10, spec.n_features, dtype=torch.float64, generator=torch.Generator().manual_seed(2)
    )
    x[::3, -1] *= 300.0  # every third window: an outlier row
    with torch.no_grad():
        logit, _ = reference(model, x)
        model32, x32 = model.float(), x.float()
        unsafe = model32._may_overflow(x32)
        assert unsafe.tolist() == [i % 3 == 0 for i in range(40)]
        assert model32._may_overflow(x32[1::3]) is None  # a batch of safe windows
        assert (model32(x32).double() - logit).abs().max() < 1e-5
        monkeypatch.setattr(liquid_ho, "_SAFE_EXP", math.inf)  # no routing: e^a' = ∞
        error = (model32(x32).double() - logit).abs()
    assert error[unsafe].min() > 1e-5 and error[~unsafe].max() < 1e-5


def test_fast_path_sees_every_change_of_the_weights():
    """The inference path caches its fused weights: an in-place update, a new state dict
    or a dtype change must all reach the next call."""
    spec = INPUT_SPECS["full"]
    model = build_model("liquid-ho", spec, 10, seed=4).eval()
    other = build_model("liquid-ho", spec, 10, seed=9)
    x = torch.randn(16, 10, spec.n_features, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        before = model(x)
        model.encoders[1].A_h.add_(0.3)  # what an optimiser step does
        stepped = model(x)
        assert (stepped - before).abs().max() > 1e-3
        model.double()  # new tensors of another dtype
        assert (model(x.double()) - reference(model, x.double())[0]).abs().max() < 1e-6
        model.load_state_dict(other.double().state_dict())
        assert (model(x.double()) - reference(other, x.double())[0]).abs().max() < 1e-6


def _run_of(x: torch.Tensor) -> torch.Tensor:
    """The padded run whose windows are ``x[0]``, ``x[1]``, … when ``x`` slides by one row."""
    return torch.cat([x[:, 0], x[-1, 1:]])


@pytest.mark.parametrize(
    ("options", "chunk"),
    [({}, 7), ({"d_h": 24, "d_f": 40, "tau_min": 0.3, "delta_l": 2.0}, 256)],
)
def test_float64_run_path_equals_the_per_equation_reference(options, chunk):
    """``run_logits`` in float64 (the g-space path the detectors score with) against
    Eqs. 11–15 one equation at a time: chunks with a partial last one, d_f ≠ d_h."""
    spec = INPUT_SPECS["full"]
    model = build_model("liquid-ho", spec, 10, seed=6, **options).double().eval()
    rows = torch.randn(
        60, spec.n_features, dtype=torch.float64, generator=torch.Generator().manual_seed(5)
    )
    windows = rows.unfold(0, 10, 1).permute(0, 2, 1)  # (51, 10, F), sliding by one row
    assert torch.equal(_run_of(windows), rows)
    with torch.no_grad():
        logit, _ = reference(model, windows)
        got = model.run_logits(rows, chunk=chunk)
    assert got.shape == logit.shape
    assert float((got - logit).abs().max()) < 1e-12
    assert float(logit.std()) > 1e-2  # the windows do differ


def test_float64_run_path_sees_a_change_of_any_weight():
    """The g-space path caches weights folded from every layer (the head too): a change
    of the readout alone must reach the next call."""
    spec = INPUT_SPECS["full"]
    model = build_model("liquid-ho", spec, 10, seed=7).double().eval()
    rows = torch.randn(30, spec.n_features, dtype=torch.float64)
    with torch.no_grad():
        before = model.run_logits(rows)
        model.readout.bias.add_(0.25)
        after = model.run_logits(rows)
        want, _ = reference(model, rows.unfold(0, 10, 1).permute(0, 2, 1))
    assert float((after - before - 0.25).abs().max()) < 1e-12
    assert float((after - want).abs().max()) < 1e-12


def test_liquid_ho_defaults_follow_the_paper():
    model = LiquidHO(INPUT_SPECS["full"])
    assert (model.window, model.d_h, model.tau_min, model.encoder) == (10, 64, 0.10, "liquid")
    assert model.hparams["delta_l"] == 1.0 and model.d_f == 64


def test_encoder_swap_keeps_coupling_fusion_and_head():
    spec = INPUT_SPECS["aux-only"]
    liquid = build_model("liquid-ho", spec, 10, d_h=16)
    keep = {k for k in liquid.state_dict() if not k.startswith("encoders.")}
    for encoder in ("lstm", "gru"):
        swapped = build_model("liquid-ho", spec, 10, d_h=16, encoder=encoder)
        names = set(swapped.state_dict())
        assert keep <= names and any(k.startswith("encoders.2.weight_ih") for k in names)
        out = swapped(torch.randn(4, 10, spec.n_features))
        assert out.shape == (4,)
        assert swapped.fused_sequence(torch.randn(4, 10, spec.n_features)).shape == (4, 10, 16)


def test_bad_hyper_parameters_and_inputs_are_one_line_errors():
    spec = INPUT_SPECS["full"]
    with pytest.raises(ConfigError, match="tau_min must be a positive number"):
        LiquidHO(spec, tau_min=0.0)
    with pytest.raises(ConfigError, match="unknown encoder"):
        LiquidHO(spec, encoder="rnn")
    with pytest.raises(ConfigError, match=r"expected windows \(B, L, 20\)"):
        LiquidHO(spec)(torch.zeros(2, 10, 3))
    with pytest.raises(ConfigError, match="unknown learned model"):
        build_model("nope", spec)


def test_seeded_construction_is_reproducible_and_leaves_global_rng_alone():
    spec = INPUT_SPECS["full"]
    state = torch.random.get_rng_state()
    a = build_model("liquid-ho", spec, seed=5).state_dict()
    b = build_model("liquid-ho", spec, seed=5).state_dict()
    c = build_model("liquid-ho", spec, seed=6).state_dict()
    assert torch.equal(torch.random.get_rng_state(), state)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["encoders.0.A_h"], c["encoders.0.A_h"])


SMALL = {
    "liquid-ho": {"d_h": 8},
    "lstm": {"d_h": 8},
    "gru": {"d_h": 8},
    "tcn": {"channels": 8},
    "transformer": {"d_model": 8, "nhead": 2, "dim_feedforward": 16},
    "cfc": {"units": 8, "backbone_units": 16},
}
CASES = [(a, {}) for a in architectures()] + [
    ("liquid-ho", {"encoder": "lstm"}),
    ("liquid-ho", {"encoder": "gru"}),
]


@pytest.mark.parametrize(
    ("arch", "extra"), CASES, ids=[a + "".join(f"-{v}" for v in e.values()) for a, e in CASES]
)
def test_streaming_equals_batch_over_padded_windows(arch, extra):
    spec, window = INPUT_SPECS["full"], 6
    rng = np.random.default_rng(7)
    raw = rng.normal(1.0, 2.0, size=(4 + 17 + 9, spec.n_features)).astype(np.float32)
    segment = np.repeat([3, 8, 9], [4, 17, 9])  # the first is shorter than L
    scaler = FeatureScaler().fit(raw)
    rows = scaler.transform(raw)
    model = build_model(arch, spec, window, seed=1, **SMALL.get(arch, {}), **extra)
    if arch.startswith("snapshot-"):
        x = rng.normal(size=(200, window, spec.n_features)).astype(np.float32)
        model.fit(x, (x[:, -1, 0] > 0).astype(int))
    batch = score_rows(model, rows, segment)
    scorer = StreamingScorer(model, scaler)
    stream = np.array([scorer.update(r, s) for r, s in zip(raw, segment, strict=True)])
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-5)
    assert np.ptp(batch) > 1e-4  # not a constant output
    scorer.reset()  # a reset replays identically
    again = np.array([scorer.update(r, s) for r, s in zip(raw, segment, strict=True)])
    np.testing.assert_array_equal(again, stream)


def test_streaming_rejects_bad_rows():
    scorer = StreamingScorer(build_model("liquid-ho", INPUT_SPECS["full"], 10, d_h=8))
    with pytest.raises(ConfigError, match="expected a feature row of 20 values"):
        scorer.update(np.zeros(3))
    with pytest.raises(DataError, match=r"non-finite values at column\(s\) \[4\]"):
        scorer.update(np.where(np.arange(20) == 4, np.nan, 0.0))


def test_liquid_ho_uses_its_fast_streaming_path():
    model = build_model("liquid-ho", INPUT_SPECS["full"], 10, d_h=8)
    assert StreamingScorer(model).fast_path
    swapped = build_model("liquid-ho", INPUT_SPECS["full"], 10, d_h=8, encoder="gru")
    assert not StreamingScorer(swapped).fast_path


def test_every_torch_model_maps_windows_to_one_logit_each():
    spec = INPUT_SPECS["blind"]
    x = torch.randn(5, 10, spec.n_features)
    for arch in architectures():
        if arch.startswith("snapshot-"):
            continue
        out = build_model(arch, spec, 10, **SMALL[arch])(x)
        assert out.shape == (5,) and torch.isfinite(out).all(), arch
    w = Windows.from_arrays(x.numpy())
    assert len(w) == 5


def test_random_forest_fast_path_equals_scikit_learn_bit_for_bit():
    spec = INPUT_SPECS["full"]
    rng = np.random.default_rng(3)
    windows = rng.normal(size=(400, 4, spec.n_features)).astype(np.float32)
    labels = (windows[:, -1, 0] + 0.3 * rng.normal(size=400) > 0).astype(int)
    model = build_model("snapshot-rf", spec, 4, n_estimators=30).fit(windows, labels)
    probe = rng.normal(size=(256, 4, spec.n_features))
    want = model.model_.predict_proba(probe[:, -1, :])[:, 1]
    assert np.array_equal(model.predict_proba(probe), want)
    assert 0.0 < want.mean() < 1.0
