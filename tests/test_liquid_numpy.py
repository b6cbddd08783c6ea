"""The deployment liquid-HO detectors score in numpy, equal to torch's float64 path.

torch stays the reference: every test here builds the torch model the detector used before
(:func:`load_checkpoint` without ``scoring``, then ``.double()``) and holds the numpy path
(:mod:`spoofbench.learned.numpy_liquid`) equal to it to 1e-9 in score (it is ~1e-14). The
main job's liquid-HO scoring imports no torch: a fresh interpreter judges it through the
evaluation core and is asked.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from safetensors import safe_open
from safetensors.numpy import save_file

from spoofbench.detectors import make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.learned import SHIPPED_CHECKPOINTS, shipped_checkpoint
from spoofbench.errors import DataError
from spoofbench.learned.checkpoint import _layout, load_checkpoint
from spoofbench.learned.features import INPUT_SPECS
from spoofbench.learned.inference import stream_logits
from spoofbench.learned.liquid_ho import LiquidHO
from spoofbench.learned.numpy_liquid import NumpyLiquidHO, state_layout

#: Every shipped deployment liquid-HO checkpoint: (detector name, parameters, rate).
LIQUID = [
    case
    for case in SHIPPED_CHECKPOINTS
    if case[0].startswith("liquid-ho") and not case[0].endswith("-paper")
]
#: The conformance check's bound on a score's difference (the brief's: ~1e-9).
TOLERANCE = 1e-9


def _id(case: tuple[str, dict, float]) -> str:
    name, params, rate = case
    return f"{name}{'-' + params['inputs'] if params else ''}-{rate:g}hz"


def tables_at(rate_hz: float) -> tuple[list[pd.DataFrame], list[pd.DataFrame]]:
    """Clean fit tables, and test tables of different lengths (two segments with an outage,
    an attacked one, a one-frame table) at ``rate_hz``."""
    duration = 30.0 if rate_hz == 10.0 else 120.0
    kw = dict(duration_s=duration, rate_hz=rate_hz)
    split = dict(segments=2, outage=(duration * 0.4, 3.0 / rate_hz))
    tests = [
        handmade_episode(1, **kw, **split).observations(),
        handmade_episode(2, attack="ramp", rate=0.5, onset_s=duration / 4, **kw).observations(),
        handmade_episode(3, duration_s=duration / 3, rate_hz=rate_hz).observations(),
    ]
    tests.append(tests[0].iloc[:1].copy())
    return [handmade_episode(4, **kw).observations()], tests


def torch_twin(det):
    """The detector ``det`` as it scored before numpy: the torch model in float64."""
    ck = load_checkpoint(
        shipped_checkpoint(det.arch, det.inputs, det.rate_hz_, det.protocol),
        rate_hz=det.rate_hz_,
        inputs=det.inputs,
        protocol=det.protocol,
    )
    ck.model.double()
    return ck


@pytest.mark.parametrize("case", LIQUID, ids=_id)
def test_numpy_scores_equal_torch_float64_scores(case):
    name, params, rate = case
    fit, tests = tables_at(rate)
    det = make_detector(name, **params).fit(fit)
    assert isinstance(det.checkpoint_.model, NumpyLiquidHO)
    many = det.score_many(tests)
    ck = det.checkpoint_
    reference = torch_twin(det)
    torch_many = [reference.score_rows(ck.features(t), t["segment"].to_numpy()) for t in tests]
    assert isinstance(reference.model, LiquidHO)  # two implementations, not one twice
    worst = max(float(np.max(np.abs(a - b))) for a, b in zip(many, torch_many, strict=True))
    assert worst <= TOLERANCE, worst
    # score_batch (one table, segment by segment) is the same numbers
    for table, scores in zip(tests, many, strict=True):
        np.testing.assert_allclose(det.score_batch(table), scores, rtol=0, atol=TOLERANCE)


def test_scores_are_bit_reproducible_run_to_run():
    fit, tests = tables_at(10.0)
    first = make_detector("liquid-ho").fit(fit).score_many(tests)
    det = make_detector("liquid-ho").fit(fit)
    for _ in range(2):
        again = det.score_many(tests)
        assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    # Stepped with others, a segment rounds like one alone to ~1e-15 (a batched GEMM's
    # blocking depends on the batch size; docs/learned.md, 'Scoring'), as in torch.
    for table, scores in zip(tests, first, strict=True):
        np.testing.assert_allclose(det.score_many([table])[0], scores, rtol=0, atol=1e-12)


def test_streaming_is_the_torch_models_stream_bit_for_bit():
    fit, tests = tables_at(10.0)
    det = make_detector("liquid-ho").fit(fit)
    ck = det.checkpoint_
    mine = ck.model.streamer()
    theirs = torch_twin(det).model.streamer()
    rows = ck.features(tests[1])
    a = np.array([mine.step(r) for r in rows.astype(np.float32)])
    b = np.array([theirs.step(r) for r in rows.astype(np.float32)])
    assert np.array_equal(a, b)
    # and the detector's update path streams what its batch path scores
    det.reset_state()
    streamed = np.array([det.update(f) for f in tests[1].to_dict("records")])
    np.testing.assert_allclose(streamed, det.score_batch(tests[1]), rtol=0, atol=1e-5)


def test_an_overflowing_pre_activation_takes_the_exact_logaddexp():
    """Rows large enough that e^a' overflows float64 (a' > 700): τ is a' itself, as
    torch's logaddexp gives it, and no logit is inf or nan."""
    path = shipped_checkpoint("liquid-ho", "full", 10.0, "deployment")
    numpy_model = load_checkpoint(path, scoring=True).model
    torch_model = load_checkpoint(path).model.double()
    rng = np.random.default_rng(0)
    big = rng.normal(scale=3e3, size=(40, numpy_model.spec.n_features))
    small = rng.normal(size=(25, numpy_model.spec.n_features))
    segments = [big, small, np.concatenate([small, big])]
    weights = numpy_model.weights
    # the test means something: a first row's τ pre-activation passes the limit
    first = np.matmul(weights.fused[:, : weights.d_h, weights.d_h :], weights.stream_inputs(big.T))
    assert (first > 700).any()
    mine = stream_logits(numpy_model, segments)
    theirs = stream_logits(torch_model, segments)
    for a, b in zip(mine, theirs, strict=True):
        assert np.isfinite(a).all()
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("inputs", ["full", "blind", "velocity", "aux-only", "eta-only"])
def test_the_numpy_tensor_layout_is_the_torch_models(inputs):
    spec = INPUT_SPECS[inputs]
    model = LiquidHO(spec, 10, d_h=8, d_f=5, memory="stream")
    sizes = [len(s) for s in spec.stream_indices()]
    assert state_layout(sizes, 8, 5) == _layout(model.state_dict())


def _rewrite(path: Path, out: Path, edit) -> Path:
    with safe_open(str(path), framework="np") as fh:
        meta = fh.metadata()
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
    edit(tensors)
    save_file(tensors, str(out), metadata=meta)
    return out


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.pop("fusion.bias"), r"missing 'fusion\.bias'"),
        (lambda t: t.update(extra=np.zeros(1, np.float32)), "unexpected 'extra'"),
        (
            lambda t: t.update({"encoders.1.A_xi": np.zeros((64, 5), np.float32)}),
            r"'encoders\.1\.A_xi' is \(64, 5\) float32, expected \(64, 6\) float32",
        ),
        (
            lambda t: t.update({"readout.bias": t["readout.bias"].astype(np.float64)}),
            "is \\(1,\\) float64, expected \\(1,\\) float32",
        ),
    ],
)
def test_the_numpy_path_refuses_misfit_weights_as_torch_does(tmp_path, edit, message):
    path = shipped_checkpoint("liquid-ho", "full", 10.0, "deployment")
    bad = _rewrite(path, tmp_path / "bad.safetensors", edit)
    for scoring in (True, False):
        with pytest.raises(DataError, match=message) as err:
            load_checkpoint(bad, scoring=scoring)
        assert "weights do not match architecture 'liquid-ho'" in str(err.value)


def test_other_checkpoints_load_into_torch_in_float64_for_scoring():
    import torch

    paper = load_checkpoint(shipped_checkpoint("liquid-ho", "full", 10.0, "paper"), scoring=True)
    assert isinstance(paper.model, LiquidHO) and paper.model.memory == "window"
    assert next(paper.model.parameters()).dtype == torch.float64
    lstm = load_checkpoint(shipped_checkpoint("lstm", "full", 10.0, "deployment"), scoring=True)
    assert next(lstm.model.parameters()).dtype == torch.float64
    plain = load_checkpoint(shipped_checkpoint("liquid-ho", "full", 10.0, "deployment"))
    assert isinstance(plain.model, LiquidHO)  # without scoring: the trainable torch model


def test_the_main_jobs_liquid_ho_scoring_imports_no_torch():
    """Fit, threshold and score liquid-HO through the evaluation core (batch and stream),
    in a fresh interpreter: torch and the scikit-learn baselines are never imported."""
    code = """
import json, sys
from spoofbench.detectors import make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.evaluation import CalibrationSet, TestSet, judge
from spoofbench.runner import score_stack
calibration = CalibrationSet([handmade_episode(100 + i, duration_s=60.0) for i in range(3)])
attacked = [handmade_episode(i, duration_s=60.0, attack="ramp", rate=0.5) for i in range(2)]
clean = [handmade_episode(10 + i, duration_s=60.0) for i in range(2)]
det = make_detector("liquid-ho")
result = judge(det, calibration, TestSet(attacked, clean=clean))
streamed = score_stack(attacked[0], [det])[0][det.info_key]
print(json.dumps({
    "error": result.error,
    "model": type(det.checkpoint_.model).__name__,
    "streamed": [len(streamed), len(attacked[0])],
    "torch": sorted(m for m in sys.modules if m == "torch" or m.startswith("torch.")),
    "baselines": "spoofbench.learned.baselines" in sys.modules,
}))
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    seen = json.loads(out.stdout.splitlines()[-1])
    assert seen["error"] is None and seen["model"] == "NumpyLiquidHO", seen
    assert seen["streamed"][0] == seen["streamed"][1] > 0
    assert seen["torch"] == [] and not seen["baselines"], seen
