"""The run's pre-flight check of a built-in with non-default parameters is cached by code
fingerprint and parameters; a plugin is checked every time."""

from __future__ import annotations

from spoofbench import runner
from spoofbench.detectors import make_detector
from spoofbench.detectors.residual import Cusum


class MyCusum(Cusum):  # a plugin: its module is not spoofbench's
    name = "my-cusum"


def _counting(monkeypatch) -> list[str]:
    calls: list[str] = []
    real = runner.quick_check

    def counted(det, **kw):
        calls.append(det.info_key)
        return real(det, **kw)

    monkeypatch.setattr(runner, "quick_check", counted)
    return calls


def test_a_builtin_verdict_is_cached_by_its_parameters(monkeypatch, tmp_path):
    calls = _counting(monkeypatch)
    check = runner.quick_check_uncertified
    assert check(make_detector("cusum"), rate_hz=10.0, cache_dir=tmp_path) is None
    assert calls == []  # defaults: certified by the test suite
    tuned = make_detector("cusum", k=0.3)
    assert check(tuned, rate_hz=10.0, cache_dir=tmp_path) is None
    assert check(make_detector("cusum", k=0.3), rate_hz=10.0, cache_dir=tmp_path) is None
    assert calls == ["cusum"]  # checked once, then read back
    assert check(make_detector("cusum", k=0.4), rate_hz=10.0, cache_dir=tmp_path) is None
    assert check(make_detector("cusum", k=0.3), rate_hz=1.0, cache_dir=tmp_path) is None
    assert calls == ["cusum"] * 3  # other parameters, another rate: checked again
    for f in (tmp_path / "checks").iterdir():  # a damaged entry is checked again
        f.write_text("{not json")
    assert check(make_detector("cusum", k=0.3), rate_hz=10.0, cache_dir=tmp_path) is None
    assert len(calls) == 4


def test_a_plugin_is_checked_every_time(monkeypatch, tmp_path):
    calls = _counting(monkeypatch)
    for _ in range(2):
        assert runner.quick_check_uncertified(MyCusum(), rate_hz=10.0, cache_dir=tmp_path) is None
    assert calls == ["my-cusum", "my-cusum"]
    assert not (tmp_path / "checks").exists()
