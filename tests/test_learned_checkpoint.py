"""Checkpoints: a round trip reproduces the model and its statistics; bad files are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from learned_data import fitted_normalizer
from safetensors.torch import save_file

from spoofbench.errors import ConfigError, DataError
from spoofbench.learned.checkpoint import load_checkpoint, read_config, save_checkpoint
from spoofbench.learned.features import INPUT_SPECS, FeatureScaler
from spoofbench.learned.models import build_model
from spoofbench.learned.train import TrainResult

SPEC = INPUT_SPECS["blind"]


@pytest.fixture()
def saved(tmp_path):
    model = build_model("liquid-ho", SPEC, 8, seed=4, d_h=12, tau_min=0.05)
    rows = np.random.default_rng(0).normal(2.0, 3.0, size=(100, SPEC.n_features))
    scaler = FeatureScaler().fit(rows)
    norm = fitted_normalizer()
    result = TrainResult(3, 0.91, 2.5, 5, True, 1000, 200, 12.0, [{"epoch": 1, "val_f1": 0.5}])
    path = save_checkpoint(
        tmp_path / "ckpt" / "liquid.safetensors",
        model,
        scaler=scaler,
        normalizer=norm,
        rate_hz=10.0,
        train_result=result,
        provenance={"trained_on": "unit-test drives", "seeds": [1, 2]},
    )
    return path, model, scaler, norm


def test_round_trip_restores_model_statistics_and_provenance(saved):
    path, model, scaler, norm = saved
    ck = load_checkpoint(path, arch="liquid-ho", rate_hz=10.0, inputs="blind")
    x = torch.randn(6, 8, SPEC.n_features)
    with torch.no_grad():
        assert torch.equal(ck.model(x), model.eval()(x))
    assert ck.window == 8 and ck.model.tau_min == 0.05 and ck.model.d_h == 12
    assert ck.spec == SPEC and ck.rate_hz == 10.0
    np.testing.assert_array_equal(ck.scaler.mean_, scaler.mean_)
    np.testing.assert_allclose(ck.normalizer.whitener_, norm.whitener_)
    config = read_config(path)
    assert config["provenance"]["trained_on"] == "unit-test drives"
    assert torch.__version__.startswith(config["provenance"]["packages"]["torch"])
    assert config["train"]["best_val_f1"] == 0.91 and "command" in config["provenance"]
    assert not list(path.parent.glob(".*tmp"))  # atomic: no leftovers


@pytest.mark.parametrize("arch", ["lstm", "gru", "tcn", "transformer", "cfc"])
def test_every_torch_baseline_round_trips(tmp_path, arch, saved):
    _, _, scaler, norm = saved
    model = build_model(arch, SPEC, 8, seed=2)
    path = save_checkpoint(
        tmp_path / f"{arch}.safetensors", model, scaler=scaler, normalizer=norm, rate_hz=1.0
    )
    x = torch.randn(3, 8, SPEC.n_features)
    with torch.no_grad():
        assert torch.equal(load_checkpoint(path).model(x), model.eval()(x))


def test_missing_and_pickled_and_corrupt_files_are_refused(tmp_path, saved):
    with pytest.raises(DataError, match="not found"):
        load_checkpoint(tmp_path / "nope.safetensors")
    pickle_path = tmp_path / "model.pt"
    torch.save(build_model("lstm", SPEC, 8).state_dict(), pickle_path)
    with pytest.raises(DataError, match="torch pickle"):
        load_checkpoint(pickle_path)
    legacy = tmp_path / "legacy.pt"
    torch.save({"w": torch.zeros(2)}, legacy, _use_new_zipfile_serialization=False)
    with pytest.raises(DataError, match="torch pickle"):
        load_checkpoint(legacy)
    path = saved[0]
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(path.read_bytes()[:200])
    with pytest.raises(DataError, match="not a readable safetensors"):
        load_checkpoint(truncated)
    bare = tmp_path / "bare.safetensors"
    save_file({"w": torch.zeros(2)}, bare)
    with pytest.raises(DataError, match="without a spoofbench config"):
        load_checkpoint(bare)


def _rewrite(path, tmp_path, *, config_edit=None, tensor_edit=None):
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata()
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
    config = json.loads(meta["spoofbench"])
    if config_edit:
        config_edit(config)
    if tensor_edit:
        tensor_edit(tensors)
    out = tmp_path / "edited.safetensors"
    save_file(tensors, out, metadata={"spoofbench": json.dumps(config)})
    return out


def test_weights_that_do_not_fit_the_architecture_are_refused(tmp_path, saved):
    path = saved[0]

    def grow(config):
        config["hparams"]["d_h"] = 16

    with pytest.raises(DataError, match=r"do not match architecture 'liquid-ho'.*\(16, \d+\)"):
        load_checkpoint(_rewrite(path, tmp_path, config_edit=grow))

    def drop(tensors):
        del tensors["fusion.weight"]

    with pytest.raises(DataError, match="missing 'fusion.weight'"):
        load_checkpoint(_rewrite(path, tmp_path, tensor_edit=drop))

    def other_arch(config):
        config["arch"] = "lstm"
        config["hparams"] = {"d_h": 12}

    with pytest.raises(DataError, match="do not match architecture 'lstm'"):
        load_checkpoint(_rewrite(path, tmp_path, config_edit=other_arch))
    with pytest.raises(ConfigError, match="architecture 'liquid-ho', not 'lstm'"):
        load_checkpoint(path, arch="lstm")

    def unknown(config):
        config["arch"] = "mystery"

    with pytest.raises(DataError, match="cannot rebuild architecture 'mystery'"):
        load_checkpoint(_rewrite(path, tmp_path, config_edit=unknown))


def test_other_sensor_rate_or_input_set_needs_an_explicit_override(saved):
    path = saved[0]
    with pytest.raises(ConfigError, match=r"trained for 10 Hz data, these data are 1 Hz"):
        load_checkpoint(path, rate_hz=1.0)
    with pytest.raises(ConfigError, match="input set 'blind', not 'full'"):
        load_checkpoint(path, inputs="full")
    ck = load_checkpoint(path, rate_hz=1.0, inputs="full", allow_mismatch=True)
    assert ck.rate_hz == 10.0


def test_snapshot_classifiers_have_no_checkpoint(tmp_path, saved):
    _, _, scaler, norm = saved
    snap = build_model("snapshot-rf", SPEC, 8)
    with pytest.raises(ConfigError, match="snapshot classifiers are retrained"):
        save_checkpoint(
            tmp_path / "x.safetensors", snap, scaler=scaler, normalizer=norm, rate_hz=10.0
        )


def test_a_loaded_checkpoint_scores_an_observation_table_batch_equal_to_streaming(saved):
    from learned_data import drive

    ck = load_checkpoint(saved[0])
    table = drive(5, duration_s=6.0)
    table.loc[25:, "segment"] = 1
    batch = ck.score_table(table)
    features, scorer = ck.streamers()
    stream = [
        scorer.update(features.update(frame), frame["segment"])
        for frame in table.to_dict("records")
    ]
    np.testing.assert_allclose(stream, batch, atol=1e-5, rtol=0)
    assert batch.shape == (len(table),) and np.all((batch > 0) & (batch < 1))
