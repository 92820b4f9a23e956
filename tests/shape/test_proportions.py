"""augkit.shape.proportions measures a car in the parametric family's terms: check it on generated cars."""

import numpy as np

from augkit.shape.parametric import CarParams, generate_car
from augkit.shape.proportions import class_percentiles, measure_car


def test_measures_recover_the_parameters_of_a_generated_car():
    p = CarParams(
        length=4.5,
        width=1.8,
        height=1.45,
        wheelbase_frac=0.6,
        ground_clearance=0.22,
        mirror_width=0.11,
        hood_frac=0.26,
        windshield_frac=0.2,
        rear_window_frac=0.15,
        deck_frac=0.08,
    )
    mesh = generate_car(p)
    m = measure_car(mesh, (mesh.extents[0], mesh.extents[1], mesh.metadata["body_width"]))
    assert abs(m["wheelbase_frac"] - 0.6) < 0.02
    assert abs(m["ground_clearance"] - 0.22) < 0.03
    assert abs(m["mirror_width"] - 0.11) < 0.01
    assert m["prof_rms"] < 0.02  # the profile model fits its own cars
    assert abs(m["hood_frac"] - 0.26) < 0.04 and abs(m["windshield_frac"] - 0.2) < 0.05


def test_class_percentiles():
    rows = [{"a": float(v), "b": np.nan} for v in range(11)]
    out = class_percentiles(rows, ["car"] * 11)
    assert out["car"]["a"] == [1.0, 5.0, 9.0] and "b" not in out["car"]
