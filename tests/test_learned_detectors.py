"""The shipped checkpoints: every learned detector runs out of the box and is conformant.

For each registered paper-protocol detector and each shipped rate (10 Hz highway, 1 Hz
rover / AV-GPS), for the quality-blind variants at 1 Hz, and for every shipped
deployment-protocol checkpoint (``SHIPPED_CHECKPOINTS``): the conformance check passes on
short hand-made episodes at that rate; streaming through the gym wrapper equals the
checkpoint's own float32 batch path to 1e-5; a checkpoint for another rate or input set
is refused unless ``allow_mismatch``; and each file records the command that trained it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spoofbench.detectors import make_detector
from spoofbench.detectors.check import check_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.learned import (
    CHECKPOINT_DIR,
    SCENARIO_AT_RATE,
    SHIPPED_CHECKPOINTS,
    checkpoint_name,
    shipped_checkpoint,
)
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.learned.checkpoint import load_checkpoint, read_config
from spoofbench.runner import score_stack

SHIPPED = list(SHIPPED_CHECKPOINTS)


def _id(case: tuple[str, dict, float]) -> str:
    name, params, rate = case
    return f"{name}{'-' + params['inputs'] if params else ''}-{rate:g}hz"


def episodes_at(rate_hz: float, seed: int = 0) -> tuple[list[Episode], list[pd.DataFrame]]:
    """Short clean and attacked episodes (two segments, an outage) and a clean fit table;
    long enough at 1 Hz for full windows (L = 10) in every segment."""
    duration = 12.0 if rate_hz == 10.0 else 30.0
    kw = dict(
        duration_s=duration, rate_hz=rate_hz, segments=2, outage=(duration * 0.4, 3.0 / rate_hz)
    )
    eps = [
        handmade_episode(seed, **kw),
        handmade_episode(seed + 1, attack="ramp", rate=0.5, onset_s=duration / 4, **kw),
    ]
    fit = [handmade_episode(seed + 2, duration_s=2 * duration, rate_hz=rate_hz).observations()]
    return eps, fit


@pytest.mark.parametrize("case", SHIPPED, ids=_id)
def test_every_shipped_checkpoint_passes_the_conformance_check(case):
    name, params, rate = case
    episodes, fit = episodes_at(rate)
    # Conformance, not speed: the latency budget is a timing, checked on a quiet machine
    # by benchmarks/bench_learned_latency.py (a busy CI box would make this test flaky).
    report = check_detector(name, episodes=episodes, fit_on=fit, max_step_us=None, **params)
    assert report.passed, str(report)
    assert report.latency_us is not None and report.latency_us > 0


@pytest.mark.parametrize("case", SHIPPED, ids=_id)
def test_streaming_the_wrapper_equals_the_float32_batch_path(case):
    name, params, rate = case
    episodes, fit = episodes_at(rate, seed=7)
    det = make_detector(name, **params).fit(fit)
    inputs = det.inputs
    ck = load_checkpoint(
        shipped_checkpoint(det.arch, inputs, rate, det.protocol), rate_hz=rate, inputs=inputs
    )
    for ep in episodes:
        stream = score_stack(ep, [det])[0][det.info_key]
        batch = ck.score_table(ep.observations())
        if det.protocol == "paper":  # a probability; a deployment score is a logit
            assert np.all((stream > 0) & (stream < 1))
        # float32 against float64: a logit of ~80 carries float32's ~1e-7 relative error
        rtol = 0 if det.protocol == "paper" else 1e-5
        np.testing.assert_allclose(stream, batch, atol=1e-5, rtol=rtol)


def test_a_checkpoint_for_another_rate_or_input_set_is_refused_unless_allowed():
    _, fit_1hz = episodes_at(1.0)
    _, fit_10hz = episodes_at(10.0)
    ten = str(shipped_checkpoint("lstm", "full", 10.0))
    with pytest.raises(ConfigError, match="trained for 10 Hz data, these data are 1 Hz"):
        make_detector("lstm-paper", checkpoint=ten).fit(fit_1hz)
    with pytest.raises(ConfigError, match="input set 'full', not 'blind'"):
        make_detector("lstm-paper", checkpoint=ten, inputs="blind").fit(fit_10hz)
    det = make_detector("lstm-paper", checkpoint=ten, allow_mismatch=True).fit(fit_1hz)
    assert det.rate_hz_ == 1.0 and det.checkpoint_.rate_hz == 10.0
    # by default the rate of the data picks the checkpoint: no mismatch to allow
    assert make_detector("lstm-paper").fit(fit_1hz).checkpoint_.rate_hz == 1.0
    assert make_detector("lstm-paper").fit(fit_10hz).checkpoint_.rate_hz == 10.0


@pytest.mark.parametrize("case", SHIPPED, ids=_id)
def test_each_checkpoint_records_the_command_that_trained_it(case):
    name, params, rate = case
    det = make_detector(name, **params)
    inputs = det.inputs
    path = shipped_checkpoint(det.arch, inputs, rate, det.protocol)
    config = read_config(path)
    assert config["protocol"] == det.protocol
    job = config["provenance"]["job"]
    assert (config["arch"], config["inputs"]["name"], config["rate_hz"]) == (det.arch, inputs, rate)
    assert (job["on"], job["env"], job["inputs"]) == ("synthetic", SCENARIO_AT_RATE[rate], inputs)
    command = config["provenance"]["train_command"]
    assert command.startswith(
        f"spoofbench train {det.arch} --on synthetic --protocol {det.protocol}"
    )
    assert command.endswith(f"--out spoofbench/checkpoints/{path.name}")
    assert path.name == checkpoint_name(det.arch, inputs, rate, det.protocol)
    assert path.stat().st_size < 2_000_000  # small enough to ship in the package


def test_no_unexpected_file_is_shipped():
    expected = set()
    for name, params, rate in SHIPPED:
        det = make_detector(name, **params)
        expected.add(checkpoint_name(det.arch, det.inputs, rate, det.protocol))
    assert {p.name for p in CHECKPOINT_DIR.glob("*.safetensors")} == expected
