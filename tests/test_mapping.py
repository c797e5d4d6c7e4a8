"""Tests of colmap_screwcal.mapping and colmap_screwcal.research.evaluation (fast: synthetic databases)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

from colmap_screwcal.errors import ScrewcalError  # noqa: E402
from colmap_screwcal.research.evaluation import (  # noqa: E402
    crop_K,
    crop_strecha,
    crop_window,
    k_errors,
    pose_errors,
    read_strecha_ground_truth,
    umeyama,
)
from colmap_screwcal.mapping import export_ply, reconstruction_summary, run_mapping  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
K_TRUE = [1000.0, 1010.0, 500.0, 380.0]  # fx, fy, cx, cy


def _synthetic(tmp_path: Path, num_frames: int = 8):
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = 1
    opts.num_cameras_per_rig = 1
    opts.num_frames_per_rig = num_frames
    opts.num_points3D = 200
    opts.camera_model_id = pycolmap.CameraModelId.PINHOLE
    opts.camera_params = K_TRUE
    opts.camera_has_prior_focal_length = True
    db_path = tmp_path / "database.db"
    db = pycolmap.Database.open(db_path)
    try:
        truth = pycolmap.synthesize_dataset(opts, db)
    finally:
        db.close()
    image_dir = tmp_path / "images"
    image_dir.mkdir()
    return db_path, image_dir, truth


def _gt_of(rec):
    gt = {}
    for image_id in rec.reg_image_ids():
        im = rec.image(image_id)
        R_cw = np.asarray(im.cam_from_world().rotation.matrix())
        gt[im.name] = (R_cw.T, np.asarray(im.projection_center()), (1024, 768))
    return gt


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("map")
    db_path, image_dir, truth = _synthetic(tmp)
    rec = run_mapping(db_path, image_dir, tmp / "out", refine="none")
    return tmp, truth, rec


# ---------------------------------------------------------------- mapping


def test_run_mapping_refine_none_registers_all_and_keeps_K(mapped):
    tmp, truth, rec = mapped
    assert rec.num_reg_images() == truth.num_reg_images() == 8
    assert (tmp / "out" / "sparse" / "0").is_dir()
    assert pycolmap.Reconstruction(tmp / "out" / "sparse" / "0").num_reg_images() == 8
    s = reconstruction_summary(rec)
    assert s["num_registered_images"] == 8
    assert s["num_points3D"] > 100
    assert s["mean_reprojection_error"] < 0.1
    (cam,) = s["cameras"].values()
    assert cam["model"] == "PINHOLE"
    np.testing.assert_allclose(cam["params"], K_TRUE)  # refine none: intrinsics untouched
    np.testing.assert_allclose(cam["K"], [[1000, 0, 500], [0, 1010, 380], [0, 0, 1]])


def test_run_mapping_global_refine_none(tmp_path):
    db_path, image_dir, _ = _synthetic(tmp_path)
    rec = run_mapping(db_path, image_dir, tmp_path / "out", mapper="global", refine="none")
    assert rec.num_reg_images() == 8
    (cam,) = rec.cameras.values()
    np.testing.assert_allclose(cam.params, K_TRUE)


def test_pose_errors_against_own_truth(mapped):
    _, truth, rec = mapped
    e = pose_errors(rec, _gt_of(truth))
    assert e["num_registered"] == e["num_evaluated"] == 8
    assert e["median_center_error_rel"] < 1e-4
    assert e["median_rotation_error_deg"] < 1e-2


def test_export_ply_has_colours(mapped, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    _, _, rec = mapped
    path = export_ply(rec, tmp_path / "points.ply")
    cloud = trimesh.load(str(path), process=False)
    assert len(cloud.vertices) == rec.num_points3D()
    colors = np.asarray(cloud.visual.vertex_colors)
    assert colors.shape == (rec.num_points3D(), 4)


def test_mapping_bad_inputs(tmp_path):
    with pytest.raises(ScrewcalError):
        run_mapping(tmp_path / "missing.db", tmp_path, tmp_path / "out")
    db_path, image_dir, _ = _synthetic(tmp_path)
    with pytest.raises(ScrewcalError):
        run_mapping(db_path, image_dir, tmp_path / "out", mapper="magic")
    with pytest.raises(ScrewcalError):
        run_mapping(db_path, image_dir, tmp_path / "out", refine="everything")
    with pytest.raises(ScrewcalError):
        run_mapping(db_path, tmp_path / "no_images", tmp_path / "out")
    with pytest.raises(ScrewcalError):
        export_ply(pycolmap.Reconstruction(), tmp_path / "x.ply")
    with pytest.raises(ScrewcalError):
        reconstruction_summary("not a reconstruction")


def test_run_mapping_nothing_registers(tmp_path):
    db_path, image_dir, _ = _synthetic(tmp_path)
    db = pycolmap.Database.open(db_path)
    try:
        db.clear_matches()
        db.clear_two_view_geometries()
    finally:
        db.close()
    with pytest.raises(ScrewcalError, match="no image registered"):
        run_mapping(db_path, image_dir, tmp_path / "out")


# ---------------------------------------------------------------- pose errors


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def test_pose_errors_similarity_invariant():
    rng = np.random.default_rng(1)
    gt, est = {}, {}
    s, Q, t = 3.7, _random_rotation(rng), rng.normal(size=3)
    for i in range(6):
        R_wc = _random_rotation(rng)
        C = rng.normal(size=3) * 2.0
        gt[f"{i}.jpg"] = (R_wc, C, (100, 80))
        # world' = s Q world + t: centres map the same way, cam_from_world' = R_cw Q^T
        est[f"{i}.jpg"] = (R_wc.T @ Q.T, s * Q @ C + t)
    e = pose_errors(est, gt)
    assert e["num_evaluated"] == 6
    assert e["median_center_error"] < 1e-9
    assert e["median_rotation_error_deg"] < 1e-5
    assert e["scale"] == pytest.approx(1 / s)
    # a known perturbation: rotate one camera by 2 degrees about its optical axis
    a = np.radians(2.0)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    est["0.jpg"] = (Rz @ est["0.jpg"][0], est["0.jpg"][1])
    e = pose_errors(est, gt)
    assert e["max_rotation_error_deg"] == pytest.approx(2.0, abs=1e-6)
    assert e["median_rotation_error_deg"] < 1e-5  # 5 of 15 pairs involve camera 0


def test_pose_errors_too_few_and_umeyama_bad():
    gt = {"a": (np.eye(3), np.zeros(3), (10, 10))}
    assert np.isnan(pose_errors({"a": (np.eye(3), np.zeros(3))}, gt)["median_center_error"])
    with pytest.raises(ScrewcalError):
        umeyama(np.zeros((4, 3)), np.ones((4, 3)))
    with pytest.raises(ScrewcalError):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


# ---------------------------------------------------------------- K errors and crops


def test_k_errors_known_answers():
    K_gt = np.array([[1000.0, 0, 500], [0, 1000, 400], [0, 0, 1]])
    K = np.array([[1010.0, 2.0, 503], [0, 990, 404], [0, 0, 1]])
    e = k_errors(K, K_gt, (1000, 800))
    assert e["fx_rel"] == pytest.approx(0.01)
    assert e["fy_rel"] == pytest.approx(-0.01)
    assert e["focal_rel"] == pytest.approx(0.01)
    assert e["pp_px"] == pytest.approx(5.0)
    assert e["pp_rel"] == pytest.approx(0.005)
    assert e["skew"] == 2.0
    assert k_errors(K_gt, K_gt, (1000, 800))["pp_px"] == 0.0
    with pytest.raises(ScrewcalError):
        k_errors(np.eye(2), K_gt, (1000, 800))
    with pytest.raises(ScrewcalError):
        k_errors(K, K_gt, (0, 800))
    with pytest.raises(ScrewcalError):
        k_errors([[-1, 0, 0], [0, 1, 0], [0, 0, 1]], K_gt, (10, 10))


K_STRECHA = np.array([[2759.48, 0, 1520.69], [0, 2764.16, 1006.81], [0, 0, 1]])


def test_crop_K_bookkeeping():
    size = (3072, 2048)
    K, s = crop_K(K_STRECHA, "full", size)
    np.testing.assert_allclose(K, K_STRECHA)
    assert s == size
    K, s = crop_K(K_STRECHA, "topleft", size)
    np.testing.assert_allclose(K, K_STRECHA)
    assert s == (2048, 1536)
    assert K[0, 2] - 1024 == pytest.approx(496.69)  # principal point ~500 px off the crop centre
    K, s = crop_K(K_STRECHA, "zoom", size)
    assert crop_window("zoom", size)[:2] == (1024, 640)
    np.testing.assert_allclose(K, [[2759.48, 0, 496.69], [0, 2764.16, 366.81], [0, 0, 1]])
    assert s == (1024, 768)
    K, s = crop_K(K_STRECHA, "half", size)
    assert s == (1536, 1024)
    np.testing.assert_allclose(K, [[1379.74, 0, 760.095], [0, 1382.08, 503.155], [0, 0, 1]])
    # the half-pixel shift: new pixel i averages old pixel centres 2i and 2i+1, so x' = (x - 0.5) / 2
    S = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1]])
    np.testing.assert_allclose(K, S @ K_STRECHA)
    with pytest.raises(ScrewcalError):
        crop_K(K_STRECHA, "quarter", size)
    with pytest.raises(ScrewcalError):
        crop_K(K_STRECHA, "topleft", (1000, 800))
    # "corner": the same 2/3 x 3/4 top-left window at any size
    assert crop_window("corner", size) == crop_window("topleft", size)
    # the out-of-sample crops of the 23rd session: the principal point moves with the window's origin
    for kind, window in (("bottomright", (1024, 512, 2048, 1536)), ("strip", (0, 717, 3072, 819)),
                         ("right", (1229, 0, 1843, 2048))):
        assert crop_window(kind, size) == window + (1.0,)
        K, s = crop_K(K_STRECHA, kind, size)
        assert s == window[2:]
        np.testing.assert_allclose(K[:2, 2], K_STRECHA[:2, 2] - np.array(window[:2]))
    K, s = crop_K(K_STRECHA, "corner", (1536, 1024))
    assert s == (1024, 768)
    np.testing.assert_allclose(K, K_STRECHA)  # a top-left crop keeps K in pixels


def test_crop_strecha_on_a_fake_scene(tmp_path):
    cv2 = pytest.importorskip("cv2")
    scene = tmp_path / "scene"
    (scene / "images").mkdir(parents=True)
    (scene / "gt" / "cameras").mkdir(parents=True)
    (scene / "gt" / "K.txt").write_text("2759.48 0 1520.69\n0 2764.16 1006.81\n0 0 1\n")
    rng = np.random.default_rng(0)
    for i in range(2):
        name = f"{i:04d}.jpg"
        img = np.zeros((2048, 3072, 3), np.uint8)
        img[::2, ::2] = 200  # a pattern whose box-filtered mean is known
        cv2.imwrite(str(scene / "images" / name), img)
        lines = ["2759.48 0 1520.69", "0 2764.16 1006.81", "0 0 1", "0 0 0",
                 "1 0 0", "0 1 0", "0 0 1", f"{i} {rng.normal():.3f} 0", "3072 2048"]
        (scene / "gt" / "cameras" / f"{name}.camera").write_text("\n".join(lines) + "\n")
    K, gt = read_strecha_ground_truth(scene)
    np.testing.assert_allclose(K, K_STRECHA)
    assert sorted(gt) == ["0000.jpg", "0001.jpg"]
    out, Kz, size = crop_strecha(scene, tmp_path / "zoom", "zoom")
    assert size == (1024, 768)
    assert cv2.imread(str(out / "0000.jpg")).shape == (768, 1024, 3)
    np.testing.assert_allclose(Kz[:2, 2], [496.69, 366.81])
    out, Kh, size = crop_strecha(scene, tmp_path / "half", "half")
    im = cv2.imread(str(out / "0001.jpg"))
    assert im.shape == (1024, 1536, 3)
    assert abs(float(im.mean()) - 50.0) < 3.0
    with pytest.raises(ScrewcalError):
        crop_strecha(scene, tmp_path / "x", "sideways")
    with pytest.raises(ScrewcalError):
        read_strecha_ground_truth(tmp_path / "nowhere")


@pytest.mark.skipif(not (DATA / "fountain-P11").is_dir(), reason=f"Strecha data not found at {DATA}")
def test_crop_strecha_real_scene(tmp_path):
    cv2 = pytest.importorskip("cv2")
    K, gt = read_strecha_ground_truth(DATA / "fountain-P11")
    np.testing.assert_allclose(K, K_STRECHA)
    assert len(gt) == 11
    R, C, size = gt["0000.jpg"]
    assert size == (3072, 2048)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-4)
    np.testing.assert_allclose(C, [-7.28137, -7.57667, 0.204446])
    out, Kz, size = crop_strecha(DATA / "fountain-P11", tmp_path / "zoom", "zoom")
    assert size == (1024, 768)
    assert len(list(out.glob("*.jpg"))) == 11
    full = cv2.imread(str(DATA / "fountain-P11" / "images" / "0003.jpg"))
    crop = cv2.imread(str(out / "0003.jpg"))
    diff = np.abs(full[640:1408, 1024:2048].astype(float) - crop.astype(float)).mean()
    assert diff < 3.0  # JPEG re-encoding only


def test_mapper_options_refine_flags():
    from colmap_screwcal.mapping import mapper_options

    o = mapper_options("incremental", "none")
    assert not (o.ba_refine_focal_length or o.ba_refine_principal_point or o.ba_refine_extra_params)
    assert not (o.mapper.abs_pose_refine_focal_length or o.mapper.abs_pose_refine_extra_params)
    o = mapper_options("incremental", "focal")
    assert o.ba_refine_focal_length and not o.ba_refine_principal_point and not o.ba_refine_extra_params
    o = mapper_options("incremental", "all", num_threads=1, seed=3)
    assert o.ba_refine_focal_length and o.ba_refine_principal_point and o.ba_refine_extra_params
    assert o.num_threads == 1 and o.random_seed == 3
    g = mapper_options("global", "all").mapper.bundle_adjustment
    assert g.refine_focal_length and g.refine_principal_point and g.refine_extra_params
    g = mapper_options("global", "none").mapper.bundle_adjustment
    assert not (g.refine_focal_length or g.refine_principal_point or g.refine_extra_params)
    with pytest.raises(ScrewcalError):
        mapper_options("incremental", "focal", num_threads=0)
    with pytest.raises(ScrewcalError):
        mapper_options("incremental", "focal", seed=-5)


# ---------------------------------------------------------------- mapper and refine names, hierarchical


def test_mapper_and_refine_names_have_docs():
    from colmap_screwcal import mapping

    assert mapping.MAPPERS == ("incremental", "global", "hierarchical")
    assert set(mapping.MAPPER_DOCS) == set(mapping.MAPPERS)
    assert mapping.REFINES[0] == "auto" and set(mapping.REFINE_DOCS) == set(mapping.REFINES)
    assert set(mapping.MAPPING_REFINES) == {"none", "focal", "all", "default"}
    assert all(isinstance(d, str) and d for d in list(mapping.MAPPER_DOCS.values()) + list(mapping.REFINE_DOCS.values()))
    with pytest.raises(ScrewcalError, match="choose_refine"):
        mapping.mapper_options("incremental", "auto")


@pytest.mark.parametrize("refine", ["none", "focal", "all", "default"])
def test_hierarchical_options_honour_refine_flags(refine):
    from colmap_screwcal.mapping import _REFINE_FLAGS, mapper_options

    o = mapper_options("hierarchical", refine, num_threads=2, seed=4)
    assert isinstance(o, pycolmap.HierarchicalPipelineOptions)
    inc = o.incremental_options
    focal, pp, extra = _REFINE_FLAGS[refine]
    assert (inc.ba_refine_focal_length, inc.ba_refine_principal_point, inc.ba_refine_extra_params) == (focal, pp, extra)
    assert (inc.mapper.abs_pose_refine_focal_length, inc.mapper.abs_pose_refine_extra_params) == (focal, extra)
    assert inc.random_seed == 4 and o.num_threads == 2


def test_run_mapping_hierarchical_on_conftest_database(synthetic_database, tmp_path):
    """The conftest database (6 images, stored K = COLMAP's guess) with the true K written: the hierarchical
    mapper registers every image and, with refine none, leaves the calibrated K exactly as written."""
    from colmap_screwcal.database_write import write_intrinsics

    s = synthetic_database
    K = s.K[1]
    write_intrinsics(s.database_path, {1: K}, backup=False)
    image_dir = tmp_path / "images"
    image_dir.mkdir()
    rec = run_mapping(s.database_path, image_dir, tmp_path / "out", mapper="hierarchical", refine="none")
    assert rec.num_reg_images() == 6
    assert rec.compute_mean_reprojection_error() < 0.5
    (cam,) = rec.cameras.values()
    np.testing.assert_allclose(cam.params, [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    assert (tmp_path / "out" / "sparse" / "0").is_dir()
    rec = run_mapping(s.database_path, image_dir, tmp_path / "out2", mapper="hierarchical", refine="focal")
    assert rec.num_reg_images() == 6
    (cam,) = rec.cameras.values()
    np.testing.assert_allclose(cam.params[2:], [K[0, 2], K[1, 2]])  # principal point fixed under "focal"


def test_run_mapping_hierarchical_synthetic(tmp_path):
    db_path, image_dir, _ = _synthetic(tmp_path)
    rec = run_mapping(db_path, image_dir, tmp_path / "out", mapper="hierarchical", refine="none")
    assert rec.num_reg_images() == 8
    (cam,) = rec.cameras.values()
    np.testing.assert_allclose(cam.params, K_TRUE)


def test_an_image_placed_against_its_matches_is_named_misplaced(synthetic_database):
    """mapping.misplaced_images: none where every image explains its matches; an image left with a tenth of its
    observations (what a pose accepted from a few of its matches keeps) is named."""
    import pycolmap

    from colmap_screwcal.mapping import image_match_shares, misplaced_images

    s = synthetic_database
    rec = pycolmap.Reconstruction(s.reconstruction)
    shares = image_match_shares(rec, s.database_path)
    assert set(shares) == set(int(i) for i in rec.reg_image_ids())
    assert all(matched > 0 and 0.9 <= share <= 1.0 for _, matched, share in shares.values())
    assert misplaced_images(rec, s.database_path, 1 / 3) == []
    victim = sorted(rec.reg_image_ids())[1]
    observed = [k for k, p in enumerate(rec.image(victim).points2D) if p.has_point3D()]
    for k in observed[: int(0.9 * len(observed))]:
        rec.delete_observation(victim, k)
    assert misplaced_images(rec, s.database_path, 1 / 3) == [victim]
    assert misplaced_images(rec, s.database_path, 0.05) == []  # a looser factor keeps it


def test_the_misplaced_share_factor_is_checked():
    from colmap_screwcal.errors import ScrewcalError
    from colmap_screwcal.options import PipelineOptions

    for ok in (0, 1 / 3, 0.5):  # 0: off
        PipelineOptions(database="db.db", misplaced_share_factor=ok).check()
    for bad in (1.0, -0.1, float("nan"), True):
        with pytest.raises(ScrewcalError, match="misplaced_share_factor"):
            PipelineOptions(database="db.db", misplaced_share_factor=bad).check()
