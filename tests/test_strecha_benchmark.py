"""A reduced version of scripts/bench_strecha.py: herzjesu-P8, top-left 2048×1536 crop (principal point about
500 px from the image centre), SIFT on images downscaled to 1000 px.  screwcal's K before any bundle
adjustment must be within the bounds of the issue, and its poses after mapping better than COLMAP's default
self-calibration (a), which this crop drives into its failure mode."""

import shutil
import warnings

import pytest

from colmap_screwcal import features, mapping, pipeline
from colmap_screwcal.research.evaluation import crop_ground_truth, crop_strecha, k_errors, pose_errors, read_strecha_ground_truth


@pytest.fixture
def herzjesu_topleft(shared_data, tmp_path):
    scene = shared_data / "herzjesu-P8"
    if not scene.is_dir():
        pytest.skip(f"{scene} is absent: the Strecha photographs are needed for this test")
    tmp = tmp_path
    image_dir, K_gt, size = crop_strecha(scene, tmp / "images", "topleft")
    db = tmp / "base.db"
    features.build_database(image_dir, db, max_num_features=4000, max_image_size=1000)
    _, gt = read_strecha_ground_truth(scene)
    return tmp, image_dir, db, K_gt, size, crop_ground_truth(gt, "topleft")


def test_screwcal_beats_colmap_default_on_an_off_centre_crop(herzjesu_topleft):
    tmp, image_dir, base, K_gt, size, gt = herzjesu_topleft
    # (a) COLMAP default: SIMPLE_RADIAL from f = 1.2·max(w, h), principal point fixed at the centre
    db_a = tmp / "a.db"
    shutil.copyfile(base, db_a)
    rec_a = mapping.run_mapping(db_a, image_dir, tmp / "a", refine="default")
    err_a = pose_errors(rec_a, gt)

    # (d) screwcal: K from the two-view geometries, then mapping as the pipeline does
    db_d = tmp / "d.db"
    shutil.copyfile(base, db_d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = pipeline.calibrate_database(db_d)
    r = res[1]
    ke = k_errors(r.K, K_gt, size)
    msg = f"K before mapping {ke}, (a) {err_a}"
    assert abs(ke["fx_rel"]) < 0.02 and abs(ke["fy_rel"]) < 0.02, msg
    assert ke["pp_rel"] < 0.02 or not r.principal_point_determined, msg
    rec_d = mapping.run_mapping(db_d, image_dir, tmp / "d", refine=pipeline.choose_refine(res))
    err_d = pose_errors(rec_d, gt)
    msg += f", screwcal {err_d}"
    assert err_d["num_registered"] == len(gt), msg
    assert err_d["median_center_error"] < err_a["median_center_error"], msg
    assert err_d["median_rotation_error_deg"] < err_a["median_rotation_error_deg"], msg
