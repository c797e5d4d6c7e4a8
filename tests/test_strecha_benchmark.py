"""A reduced version of scripts/bench_policy.py on one scene: herzjesu-P8, top-left 2048×1536 crop (principal point about
500 px from the image centre), SIFT on images downscaled to 1000 px.  screwcal's K before any bundle
adjustment must be within the bounds of the issue, and its poses after mapping better than COLMAP's default
self-calibration (a), which this crop drives into its failure mode."""

import shutil

import pytest

from colmap_screwcal import features, mapping, pipeline
from colmap_screwcal.options import PipelineOptions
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

    # (d) screwcal, as the pipeline does it (calibration, decision, mapping, fusion)
    db_d = tmp / "d.db"
    shutil.copyfile(base, db_d)
    report = pipeline.run(PipelineOptions(database=db_d, images=image_dir, output=tmp / "d", verbosity=0,
                                          figure=False))
    cal = report["cameras"]["1"]["calibration"]
    ke = k_errors(cal["K"], K_gt, size)
    msg = f"K before mapping {ke} (trusted: {cal['trusted']}), (a) {err_a}"
    if cal["trusted"]:
        assert abs(ke["fx_rel"]) < 0.02 and abs(ke["fy_rel"]) < 0.02, msg
    from pycolmap import Reconstruction

    err_d = pose_errors(Reconstruction(report["sparse"]), gt)
    msg += f", screwcal {err_d}"
    assert err_d["num_registered"] == len(gt), msg
    assert err_d["median_center_error"] < err_a["median_center_error"], msg
    assert err_d["median_rotation_error_deg"] < err_a["median_rotation_error_deg"], msg
