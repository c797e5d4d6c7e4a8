"""CalibrationOptions: every tuned constant named and documented, and check() naming a bad value in one line."""

import inspect
import re

import numpy as np
import pytest

from colmap_screwcal import CalibrationOptions, ScrewcalError, calibrate
from colmap_screwcal import calibration_options as co


def test_defaults_are_valid():
    CalibrationOptions().check()


def test_every_field_has_a_docstring():
    src = inspect.getsource(co.CalibrationOptions)
    for name in CalibrationOptions.field_names():
        m = re.search(rf"\n    {name}: [^\n]+\n    \"\"\"(.+?)\"\"\"", src, re.S)
        assert m and len(m.group(1).strip()) > 10, f"field {name} has no docstring"


def test_the_defaults_are_the_tuned_constants():
    o = CalibrationOptions()
    assert (o.bins, o.max_levels, o.max_voting_pairs, o.sample_budget, o.min_samples_per_level,
            o.max_samples_per_level, o.first_level_oversampling) == (4, 9, 24, 6000, 300, 600, 8)
    assert (o.zoom_min_vote_fraction, o.stop_half_width_principal_point, o.stop_half_width_log_focal) == \
        (0.4, 0.008, 0.016)
    assert (o.fallback_focal, o.prior_difference_step, o.bound_margin, o.mad_to_sigma, o.outlier_sigmas) == \
        (1.2, 1e-7, 0.1, 1.4826, 4.0)
    assert (o.degeneracy_ratio, o.confidence_focal_scale, o.focal_warning_rel_std,
            o.principal_point_determined_fraction) == (1e-6, 0.02, 0.05, 0.02)
    assert np.array_equal(o.search_box, co.SEARCH_BOX) and o.search_box is not co.SEARCH_BOX


@pytest.mark.parametrize("field, value", [
    ("bins", 1), ("bins", 2.5), ("max_levels", 0), ("samples_per_level", 1), ("extra_starts", -1),
    ("max_samples_per_level", 100), ("zoom_factor", 1.0), ("zoom_factor", 0.0), ("local_fraction", 1.5),
    ("outlier_sigmas", 0.0), ("mad_to_sigma", np.nan), ("degeneracy_ratio", -1e-6), ("loss", "l7"),
    ("refine", "yes"), ("search_box", np.zeros((5, 2))), ("search_box", np.ones((4, 2))), ("search_box", "box"),
    ("xtol", -1.0), ("min_pairs", True),
])
def test_bad_values_raise_one_line_naming_the_field(field, value):
    opts = CalibrationOptions(**{field: value})
    with pytest.raises(ScrewcalError, match=rf"CalibrationOptions\.{field} must be") as e:
        opts.check()
    assert "\n" not in str(e.value)


def test_calibrate_checks_its_options():
    Fs = np.stack([np.array([[0, -1, 0.2], [1, 0, -0.3], [-0.2, 0.3, 0.0]])] * 3)
    with pytest.raises(ScrewcalError, match="CalibrationOptions.bins"):
        calibrate(Fs, (500, 500), options=CalibrationOptions(bins=0))
