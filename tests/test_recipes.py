"""Building many episodes: the shared-emulation path gives each recipe's own episode."""

from __future__ import annotations

import pytest

from spoofbench.recipes import as_attack, build, build_many, recipe
from spoofbench.world import load_scenario


def same_bits(a, b) -> bool:
    """Same columns, dtypes and bits in every column (so -0.0 differs from 0.0)."""
    return list(a.columns) == list(b.columns) and all(
        a[c].dtype == b[c].dtype and a[c].to_numpy().tobytes() == b[c].to_numpy().tobytes()
        for c in a.columns
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_build_many_equals_building_each_recipe_alone(highway_short, workers):
    sc = load_scenario(highway_short)
    slow, fast = as_attack("ramp", rate=0.5), as_attack("ramp", rate=2.0)
    drift = as_attack("drift", rate=0.05, onset_fraction=[0.2, 0.6])
    recipes = [
        *(recipe(sc, s, attack=a) for s in (1, 2) for a in (slow, fast, drift)),
        *(recipe(sc, s) for s in (1, 2)),  # the clean twins
        recipe(sc, 1),  # the same clean recipe twice
        recipe(sc, 1, sensor_seed=9),  # another sensor draw of the same drive
        recipe(sc, 2, sensor_seed=9, profile="consumer", attack=slow),
    ]
    built = build_many(recipes, workers=workers)
    assert len(built) == len(recipes)
    for rec, got in zip(recipes, built, strict=True):
        want = build(rec)  # the straight path: one emulation per recipe
        assert same_bits(got.frame, want.frame), rec
        assert got.meta == want.meta and got.source == want.source
    # No two episodes share a table: a detector that writes into one changes no other.
    assert len({id(ep.frame) for ep in built}) == len(built)
    built[6].frame.loc[0, "gnss_e"] = 1e9
    assert built[8].frame.loc[0, "gnss_e"] != 1e9 and built[0].frame.loc[0, "gnss_e"] != 1e9
