"""The bound: its model is the generator's, its GLR is the exact likelihood ratio, and it
says when it is only a reference.

Each claim is checked against something independent of the filter's recursions: the
innovations of clean episodes from the real sensor emulation are white with unit
variance on every channel; the log-likelihood ratio of a known onset equals the
difference of two plain Kalman filter runs (on the attacked episode and on its clean
twin); streaming equals batch to the bit; and the batch path's blocks and candidate slots
give the scores of a plain frame-by-frame implementation of the model
(tests/bound_reference.py) to within :data:`RTOL` (:func:`assert_scores_match`).
"""

from __future__ import annotations

import numpy as np
import pytest
from bound_reference import ReferenceRun, reference_scores

from spoofbench.attacks import Attack, make_attack, register_attack
from spoofbench.detectors.bound import (
    COLUMNS,
    MEASUREMENTS,
    N_MEAS,
    Bound,
    _column,
    _Run,
    keep_candidate,
)
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.errors import ConfigError
from spoofbench.recipes import build_many, recipe
from spoofbench.world import load_scenario

#: The bound and the reference compute the same model in different (equivalent) orders of
#: floating-point operations (whitened innovations and one map for every candidate, against
#: a 7×7 inverse and products per candidate), so their scores agree to rounding, not to the
#: bit: within RTOL relative, or ATOL absolute for scores near 0, where Σρν/S − ½ Σρ²/S
#: cancels (1e-9 of a log-likelihood ratio whose threshold is ~10). The diffuse start of
#: the position (DIFFUSE_M) already costs either ~1e-10 of the filter's precision.
RTOL = ATOL = 1e-9


def assert_scores_match(got: np.ndarray, want: np.ndarray) -> None:
    """``got`` equals ``want`` to :data:`RTOL` / :data:`ATOL`, and is zero where it is."""
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)
    assert np.array_equal(got == 0, want == 0)


@pytest.fixture(scope="module")
def highway():
    return load_scenario("highway")


@pytest.mark.parametrize("profile", ["automotive", "rtk"])
def test_every_channel_is_white_with_unit_variance_on_clean_driving(highway, profile):
    eps = build_many([recipe(highway, s, profile=profile) for s in range(3)], progress=False)
    means = Bound(profile=profile).consistency([e.observations() for e in eps])
    assert set(means) == set(MEASUREMENTS)
    for channel, value in means.items():
        # 3 × ~850 frames: the mean of χ²(1) is 1 ± 0.05; first-order errors stay < 15 %.
        assert 0.85 < value < 1.15, (channel, value)


def _run(bound: Bound, table, upto: int) -> _Run:
    """The bound's run over frames 0..upto of ``table``, recording its innovations."""
    t = table["t"].to_numpy(dtype=float)[: upto + 1]
    bound._set_rate(float(t[1] - t[0]))
    run = _Run(bound, 1, record=True)
    run.feed(t, {c: table[c].to_numpy(dtype=float)[: upto + 1, None] for c in bound.uses})
    return run


@pytest.mark.parametrize("velocity", ["consistent", "truthful"])
def test_glr_of_the_true_onset_is_the_likelihood_ratio_of_two_filter_runs(highway, velocity):
    onset_frame, last = 256, 300  # 256 = 2⁸ · 1: a candidate that survives the thinning
    attack = make_attack(
        "ramp",
        rate=0.3,
        onset_s=onset_frame / 10,
        direction="bearing",
        bearing_deg=70.0,
        velocity=velocity,
    )
    clean, attacked = build_many(
        [recipe(highway, 3), recipe(highway, 3, attack=attack)], progress=False
    )
    assert keep_candidate(np.array([onset_frame]), last)[0]
    bound = Bound(**Bound.params_for_attack(attack))
    on_clean = _run(bound, clean.observations(), last)
    on_attacked = _run(bound, attacked.observations(), last)
    onsets, vsum, qsum = on_attacked.candidates()
    (j,) = np.flatnonzero(onsets == onset_frame)
    glr = vsum[0, j] - 0.5 * qsum[0, j]
    # H1 with this onset says: the attacked frames minus the attack are the clean twin's.
    llr = 0.5 * (np.sum(on_attacked.quad) - np.sum(on_clean.quad))
    assert glr > 5.0
    assert glr == pytest.approx(llr, rel=1e-6, abs=1e-6)


def test_streaming_equals_batch_bit_for_bit_and_many_equals_one(highway):
    eps = build_many([recipe(highway, s) for s in (1, 2)], progress=False)
    tables = [e.observations().iloc[:400] for e in eps]
    bound = Bound()
    many = bound.score_many(tables)
    for table, scores in zip(tables, many, strict=True):
        one = Bound().score_batch(table)
        stream = Bound()
        stream.reset_state()
        streamed = np.array([stream.update(f) for f in table.to_dict("records")])
        assert np.array_equal(one, streamed)
        np.testing.assert_allclose(scores, one, rtol=1e-9, atol=1e-9)
    assert max(s.max() for s in many) > 0


def _variants(tables, n: int) -> list:
    """``n`` tables with the times of ``tables[0]``: the given ones, then copies with small
    seeded perturbations, and the awkward cases: a late first fix (the position reference
    starts there), a GNSS fix that is valid but not finite, a stretch without Doppler."""
    rng = np.random.default_rng(7)
    out = [tb.reset_index(drop=True) for tb in tables]
    while len(out) < n:
        tb = out[len(out) % len(tables)].copy()
        for c, scale in (
            ("gnss_e", 0.3),
            ("gnss_n", 0.3),
            ("accel_long", 0.02),
            ("yaw_rate", 1e-4),
        ):
            tb[c] = tb[c] + rng.normal(0.0, scale, len(tb))
        out.append(tb)
    out[-1].loc[:29, "gnss_valid"] = 0
    out[-2].loc[50:55, "gnss_e"] = np.nan
    if "gnss_speed" in out[-3]:
        out[-3].loc[80:140, ["gnss_speed", "gnss_course"]] = np.nan
    return out


BOUNDS = [
    {},
    {"attack": {"family": "meander", "rate": 0.5, "period_s": 7.0, "cap": 2.0}},
    {"attack": {"family": "step", "rate": 2.0, "duration_s": 6.0}, "window_s": 4.0},
    {"attack": {"family": "drift", "rate": 0.1, "direction": "longitudinal"}},
    {"attack": {"family": "ramp", "rate": 0.3, "direction": "bearing", "bearing_deg": 30.0}},
]


@pytest.mark.parametrize("params", BOUNDS, ids=lambda p: p.get("attack", {}).get("family", "ramp"))
def test_lockstep_scores_are_the_frame_by_frame_models(highway, params):
    """17 episodes in lockstep (numpy's batched products see many rows, and one candidate
    at first), with late fixes, non-finite fixes and Doppler gaps."""
    eps = build_many([recipe(highway, s) for s in (1, 2)], progress=False)
    tables = _variants([e.observations().iloc[:220] for e in eps], 17)
    got = Bound(**params).score_many(tables)
    want = reference_scores(Bound(**params), tables)
    for g, w in zip(got, want, strict=True):
        assert_scores_match(g, w)
    assert max(g.max() for g in got) > 0


class ExtendedRun(ReferenceRun):
    """The reference's update in 80-bit extended precision (``np.longdouble``), a 7×7
    Gauss–Jordan inverse for numpy's float64-only one: the model's arithmetic with about
    1e-19 rounding instead of 1e-16."""

    def _update(self, z: np.ndarray, h: np.ndarray, r: np.ndarray, d: np.ndarray) -> None:
        ext = np.longdouble
        absent = ~np.isfinite(r)
        h = np.where(absent[:, :, None], 0.0, h).astype(ext)
        z = np.where(absent, 0.0, z).astype(ext)
        d = np.where(absent[:, None, :], 0.0, d).astype(ext)
        self.cov, self.x, self.mu = (a.astype(ext) for a in (self.cov, self.x, self.mu))
        ph = self.cov @ h.transpose(0, 2, 1)
        s = h @ ph
        idx = np.arange(N_MEAS)
        s[:, idx, idx] += np.where(absent, 1.0, r).astype(ext)
        a = np.concatenate([s, np.broadcast_to(np.eye(N_MEAS, dtype=ext), s.shape)], axis=2)
        for j in range(N_MEAS):  # S is positive definite: no pivoting needed
            a[:, j] /= a[:, j, j, None].copy()
            for i in range(N_MEAS):
                if i != j:
                    a[:, i] -= a[:, i, j, None] * a[:, j]
        s_inv = a[:, :, N_MEAS:]
        gain = ph @ s_inv
        nu = z - np.einsum("emi,ei->em", h, self.x)
        self.x = self.x + np.einsum("eim,em->ei", gain, nu)
        self.cov = self.cov - gain @ ph.transpose(0, 2, 1)
        self.cov = (self.cov + self.cov.transpose(0, 2, 1)) / 2
        rho = d - self.mu @ h.transpose(0, 2, 1)
        self.mu = self.mu + rho @ gain.transpose(0, 2, 1)
        self.vsum = self.vsum + np.einsum("ecm,em->ec", rho, np.einsum("emn,en->em", s_inv, nu))
        self.qsum = self.qsum + np.einsum("ecm,ecm->ec", rho @ s_inv, rho)


@pytest.mark.parametrize("params", [BOUNDS[0], BOUNDS[2]], ids=["ramp", "step"])
def test_scores_are_the_models_in_extended_precision(highway, params):
    """The bound's scores are the model's evaluated in 80-bit arithmetic to 1e-10 (they
    agree to ~1e-12): the diffuse start (DIFFUSE_M) costs the plain float64 update, P − K S
    Kᵀ, ~1e-9 at the first fix, which the bound's Joseph form there does not lose. 22 s
    from the start, with a late first fix, where that loss shows."""
    eps = build_many([recipe(highway, s) for s in (1, 2)], progress=False)
    tables = _variants([e.observations().iloc[:220] for e in eps], 17)
    got = Bound(**params).score_many(tables)
    bound = Bound(**params)
    t = tables[0]["t"].to_numpy(dtype=float)
    cols = {c: np.stack([_column(tb, c) for tb in tables], axis=1) for c in COLUMNS}
    bound._set_rate(float(t[1] - t[0]))
    run = ExtendedRun(bound, len(tables))
    want = np.zeros((len(t), len(tables)))
    for k in range(len(t)):
        dt = bound._dt if k == 0 else float(t[k] - t[k - 1])
        want[k] = run.step({c: v[k] for c, v in cols.items()}, float(t[k]), dt).astype(float)
    want[0] = 0.0
    np.testing.assert_allclose(np.stack(got, axis=1), want, rtol=1e-10, atol=1e-10)
    assert want.max() > 1.0


def test_blocks_carry_the_filter_and_the_candidates_exactly():
    """A 200 s hand-made episode (no Doppler, a GNSS outage at the start) fed in uneven
    blocks gives the scores of one block (to the bit) and of the reference, and at every
    frame the candidates that score are the reference's (thinned geometrically, and by a
    30 s window that ends even the coarsest)."""
    table = handmade_episode(3, duration_s=200.0, attack="ramp", rate=0.2, outage=(0.0, 4.0))
    table = table.observations()
    params = {"window_s": 30.0, "attack": {"family": "ramp", "rate": 0.2}}
    t = table["t"].to_numpy(dtype=float)
    cols = {c: _column(table, c)[:, None] for c in COLUMNS}
    bound, ref_bound = Bound(**params), Bound(**params)
    bound._set_rate(0.1)
    ref_bound._set_rate(0.1)
    whole = _Run(bound, 1).feed(t, cols)
    run, ref = _Run(bound, 1), ReferenceRun(ref_bound, 1)
    cuts = [0, 1, 2, 37, 38, 600, 1024, 1025, len(t)]
    for a, b in zip(cuts[:-1], cuts[1:], strict=False):
        part = run.feed(t[a:b], {c: v[a:b] for c, v in cols.items()})
        assert np.array_equal(part, whole[a:b])
        for k in range(a, b):
            dt = ref_bound._dt if k == 0 else float(t[k] - t[k - 1])
            assert_scores_match(whole[k], ref.step({c: v[k] for c, v in cols.items()}, t[k], dt))
        assert np.array_equal(np.sort(run.candidates()[0]), np.sort(ref.scored))
    # The window has ended the candidate of frame 0, which thinning never drops.
    assert 0 not in ref.scored and t[-1] - t[ref.scored.min()] <= 30.0
    assert whole.max() > 0


def test_a_consistent_ramp_shows_its_velocity_step_at_onset(highway):
    """A ramp that fakes a consistent Doppler jumps its velocity by the rate at onset; the
    accelerometer and gyro say the car did not: the bound sees it within a second."""
    attack = make_attack("ramp", rate=0.2, onset_s=40.0)
    clean, attacked = build_many(
        [recipe(highway, 4), recipe(highway, 4, attack=attack)], progress=False
    )
    bound = Bound(**Bound.params_for_attack(attack))
    before = bound.score_batch(clean.observations())
    after = bound.score_batch(attacked.observations())
    t = attacked.frame["t"].to_numpy()
    assert after[(t >= 40.0) & (t <= 41.0)].max() > 3 * before.max()


class Spiral(Attack):
    """A rotating offset: not m(τ)·u."""

    family = "spiral-test"

    def magnitude(self, tau):
        return self.rate * tau

    def _corrupt(self, cols):
        return super()._corrupt(cols)


def test_what_the_model_cannot_represent_is_a_reference(highway):
    assert Bound().status == "bound"
    lol = make_attack("loss-of-lock")
    assert Bound(**Bound.params_for_attack(lol)).status.startswith("reference: the loss-of-lock")
    register_attack("spiral-test", Spiral, overwrite=True)
    spiral = Bound(attack={"family": "spiral-test", "rate": 0.2})
    assert spiral.status.startswith("reference: attack 'spiral-test' overrides _corrupt")
    roundabout = load_scenario("roundabout")  # 10 Hz truth, 5 Hz GNSS
    context = Bound.params_for_context(roundabout, None)
    assert context == {"profile": "consumer", "exact_kinematics": False}
    assert Bound(**context).status.startswith("reference: frames span")
    assert Bound(**Bound.params_for_context(highway, "rtk")).status == "bound"
    # A lane camera is a channel the model lacks (and the lane detector reads).
    camera = Bound(**Bound.params_for_context(load_scenario("highway-lane"), None))
    assert camera.status.startswith("reference: the lane camera is not modelled")


class Wobble(Attack):
    """A plugin family with a parameter of its own."""

    family = "wobble-test"

    def __init__(self, rate, *, wobble: float = 1.0, **options):
        super().__init__(rate, **options)
        self.wobble = wobble

    def magnitude(self, tau):
        return self.rate * tau * (1.0 + 0.1 * self.wobble * np.sin(tau))


def test_a_plugin_attacks_own_parameters_reach_the_bound():
    register_attack("wobble-test", Wobble, overwrite=True)
    attack = make_attack("wobble-test", rate=0.2, wobble=3.0, onset_s=10.0)
    bound = Bound(**Bound.params_for_attack(attack))
    assert bound.status == "bound" and bound.attack["wobble"] == 3.0
    tau = np.linspace(0.0, 20.0, 201)
    np.testing.assert_allclose(bound.shape(tau)[0], 0.2 * tau * (1 + 0.3 * np.sin(tau)))
    with pytest.raises(ConfigError) as info:
        Bound(attack={"family": "wobble-test", "rate": 0.2, "wiggle": 1.0})
    assert str(info.value).startswith("bound: option attack:") and "wiggle" in str(info.value)


def test_every_attack_parameter_reaches_the_bound_but_the_onset():
    attack = make_attack("meander", rate=0.3, period_s=12.0, cap=4.0, onset_fraction=[0.2, 0.4])
    told = Bound.params_for_attack(attack)["attack"]
    assert told["family"] == "meander" and told["period_s"] == 12.0 and told["cap"] == 4.0
    assert not any(k.startswith("onset") for k in told)
    tau = np.linspace(0.0, 40.0, 401)
    mag, _ = Bound(**Bound.params_for_attack(attack)).shape(tau)
    np.testing.assert_allclose(mag, np.clip(0.3 * tau * np.sin(2 * np.pi * tau / 12.0), -4, 4))


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"attack": {"rate": 0.2}}, "bound: option attack must name its family"),
        ({"attack": {"family": "nope", "rate": 0.2}}, "bound: option attack:"),
        ({"attack": {"family": "ramp", "rate": -1}}, "bound: option attack:"),
        ({"profile": "granite"}, "bound: option profile:"),
        ({"window_s": 0}, "bound: option window_s must be a number > 0"),
    ],
)
def test_bad_options_are_one_line(params, message):
    with pytest.raises(ConfigError) as info:
        Bound(**params)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)
