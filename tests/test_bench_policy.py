"""The pure parts of scripts/bench_policy.py and colmap_screwcal.research.bench_methods on tiny inputs:
median aggregation with failures, ratio flags, 3σ coverage, trust parsing, ground-truth layout reading
(incl. distortion), argument helpers and the markdown rendering. No feature extraction, no mapping."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from colmap_screwcal.research import bench_methods as bm

_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_policy.py"


@pytest.fixture(scope="module")
def bp():
    spec = importlib.util.spec_from_file_location("bench_policy", _SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(scene, method, seed, ok=True, **kw):
    r = {"scene": scene, "method": method, "seed": seed, "ok": ok, "num_images": 10}
    if ok:
        r.update(registered=10, center_err=0.01, center_err_rel=0.001, rot_err_deg=0.1, f_err_pct=1.0,
                 pp_err_px=5.0, times={"mapping_s": 10.0, "pipeline_s": 12.0})
    else:
        r["error"] = "boom"
    r.update(kw)
    return r


# ----------------------------------------------------------------------------------------------
# aggregation
# ----------------------------------------------------------------------------------------------


def test_median_or_none(bp):
    assert bp.median_or_none([3.0, 1.0, 2.0]) == 2.0
    assert bp.median_or_none([1.0, 3.0]) == 2.0
    assert bp.median_or_none([None, None]) is None
    assert bp.median_or_none([1.0, None, float("nan"), 5.0]) == 3.0
    # one failure out of three does not move the median to inf, two do
    assert bp.median_or_none([1.0, 2.0, math.inf]) == 2.0
    assert math.isinf(bp.median_or_none([1.0, math.inf, math.inf]))
    assert math.isinf(bp.median_or_none([1.0, math.inf]))


def test_aggregate_counts_failures_as_infinite_error(bp):
    rows = [_row("a", "m", 0, center_err=0.01), _row("a", "m", 1, center_err=0.03), _row("a", "m", 2, ok=False),
            _row("b", "m", 0, ok=False), _row("b", "m", 1, ok=False), _row("b", "m", 2, center_err=0.5)]
    med = bp.aggregate(rows)
    a, b = med[("a", "m")], med[("b", "m")]
    assert a["n_seeds"] == 3 and a["n_fail"] == 1
    assert a["center_err"] == pytest.approx(0.03)
    assert a["registered"] == 10.0
    assert math.isinf(b["center_err"]) and math.isinf(b["rot_err_deg"]) and b["registered"] == 0.0
    assert b["n_fail"] == 2
    assert a["mapping_s"] == 10.0 and a["pipeline_s"] == 12.0


def test_aggregate_nan_pose_error_of_an_ok_run_is_infinite(bp):
    # fewer than 3 evaluated images: pose_errors gives nan -> counted as failure of the metric
    med = bp.aggregate([_row("a", "m", 0, center_err=float("nan"))])
    assert math.isinf(med[("a", "m")]["center_err"])


def test_aggregate_std_trust_coverage_k1(bp):
    rows = [_row("a", "screwcal", s, std={"fx": 2.0 + s, "fy": 3.0}, trusted=(s != 1), covered_3sigma=(s == 0),
                 k1_err=-0.01 * (s + 1)) for s in range(3)]
    m = bp.aggregate(rows)[("a", "screwcal")]
    assert m["std_fx"] == 3.0 and m["std_fy"] == 3.0
    assert m["n_trusted"] == 2 and m["n_covered"] == 1 and m["n_with_std"] == 3
    assert m["k1_err_abs"] == pytest.approx(0.02)


# ----------------------------------------------------------------------------------------------
# ratios
# ----------------------------------------------------------------------------------------------


def test_ratio_edge_cases(bp):
    assert bp.ratio(2.0, 1.0) == 2.0
    assert bp.ratio(None, 1.0) is None
    assert bp.ratio(math.inf, math.inf) is None
    assert math.isinf(bp.ratio(math.inf, 1.0))
    assert bp.ratio(1.0, math.inf) == 0.0
    assert bp.ratio(0.0, 0.0) == 1.0
    assert math.isinf(bp.ratio(1.0, 0.0))


def test_ratio_rows_pick_the_best_baseline_and_flag(bp):
    rows = []
    for s in range(3):
        rows += [_row("x", "colmap_default", s, center_err=0.10, rot_err_deg=0.5),
                 _row("x", "colmap_pinhole_all", s, center_err=0.02, rot_err_deg=0.9),
                 _row("x", "viewgraph_global", s, ok=False),
                 _row("x", "screwcal", s, center_err=0.021, rot_err_deg=0.6),
                 _row("y", "colmap_default", s, center_err=0.05, rot_err_deg=0.2),
                 _row("y", "screwcal", s, center_err=0.04, rot_err_deg=0.1)]
    med = bp.aggregate(rows)
    rr = {r["scene"]: r for r in bp.ratio_rows(med, "screwcal", ["x", "y", "z"])}
    assert set(rr) == {"x", "y"}
    x = rr["x"]
    assert x["center_err"]["best_baseline"] == "colmap_pinhole_all"
    assert x["center_err"]["ratio"] == pytest.approx(1.05) and not x["center_err"]["flag"]
    assert x["rot_err_deg"]["best_baseline"] == "colmap_default"
    assert x["rot_err_deg"]["ratio"] == pytest.approx(1.2) and x["rot_err_deg"]["flag"]
    assert x["flag"]
    assert not rr["y"]["flag"] and rr["y"]["center_err"]["ratio"] == pytest.approx(0.8)


def test_ratio_rows_flag_fewer_registered_images(bp):
    rows = [_row("x", "colmap_default", 0, registered=10), _row("x", "viewgraph_global", 0, registered=8),
            _row("x", "screwcal", 0, registered=9, center_err=0.001, rot_err_deg=0.01)]
    rr = bp.ratio_rows(bp.aggregate(rows), "screwcal", ["x"])[0]
    assert rr["registered"] == {"best_baseline": "colmap_default", "best": 10.0, "value": 9.0, "flag": True}
    assert not rr["center_err"]["flag"] and rr["flag"]


def test_ratio_rows_screwcal_failure_is_flagged(bp):
    rows = [_row("x", "colmap_default", 0), _row("x", "screwcal", 0, ok=False)]
    rr = bp.ratio_rows(bp.aggregate(rows), "screwcal", ["x"])[0]
    assert math.isinf(rr["center_err"]["ratio"]) and rr["flag"]


def test_partial_registrations(bp):
    rows = [_row("x", "a", 0, registered=3), _row("x", "a", 1, registered=5), _row("x", "a", 2, ok=False)]
    assert [r["seed"] for r in bp.partial_registrations(rows)] == [0]


def test_database_mismatches(bp):
    rows = [_row("x", "a", 0, database_sha1="1"), _row("x", "b", 0, database_sha1="1"), _row("x", "c", 0),
            _row("y", "a", 0, database_sha1="1"), _row("y", "b", 0, database_sha1="2")]
    assert bp.database_mismatches(rows) == {"y": 2}


def test_time_ratio(bp):
    rows = [_row("x", "colmap_default", 0, times={"mapping_s": 10.0, "pipeline_s": 10.0}),
            _row("x", "screwcal", 0, times={"pipeline_s": 15.0})]
    t = bp.time_ratio_rows(bp.aggregate(rows), "screwcal", ["x"])[0]
    assert t["ratio"] == pytest.approx(1.5)


# ----------------------------------------------------------------------------------------------
# coverage
# ----------------------------------------------------------------------------------------------


def test_coverage_3sigma_and_trust(bp):
    K_gt = np.array([[1000.0, 0, 500], [0, 1000.0, 400], [0, 0, 1]])

    def Kb(fx, fy):
        return [[fx, 0, 500], [0, fy, 400], [0, 0, 1]]

    rows = [
        _row("x", "screwcal", 0, K_before=Kb(1005, 1004), std={"fx": 2.0, "fy": 2.0}, trusted=True),  # 2.5σ
        _row("x", "screwcal", 1, K_before=Kb(1000, 1010), std={"fx": 2.0, "fy": 3.0}, trusted=True),  # fy 3.33σ
        _row("x", "screwcal", 2, K_before=Kb(900, 900), std={"fx": 50.0, "fy": 50.0}, trusted=False),  # 2σ
        _row("y", "screwcal", 0, K_before=Kb(900, 900)),  # no std stated
        _row("x", "colmap_default", 0),
    ]
    cov = bp.coverage(rows, "screwcal", {"x": K_gt, "y": K_gt})
    assert cov["n"] == 4 and cov["n_with_std"] == 3
    covered = {(i["scene"], i["seed"]): i["covered"] for i in cov["items"]}
    assert covered == {("x", 0): True, ("x", 1): False, ("x", 2): True, ("y", 0): None}
    z1 = next(i for i in cov["items"] if i["seed"] == 1 and i["scene"] == "x")
    assert z1["z"] == pytest.approx(10 / 3) and z1["sigma_f"] == 3.0 and z1["f_err_px"] == 10.0
    assert cov["fraction_covered"] == pytest.approx(2 / 3)
    assert cov["n_trusted"] == 2 and cov["fraction_covered_trusted"] == pytest.approx(0.5)
    assert cov["n_untrusted"] == 1 and cov["fraction_covered_untrusted"] == 1.0


def test_covered_3sigma_row_level():
    K_gt = np.diag([1000.0, 1000.0, 1.0])
    assert bm.covered_3sigma(np.diag([1005.0, 1000.0, 1.0]), {"fx": 2.0, "fy": 2.0}, K_gt) is True
    assert bm.covered_3sigma(np.diag([1007.0, 1000.0, 1.0]), {"fx": 2.0, "fy": 2.0}, K_gt) is False
    assert bm.covered_3sigma(np.diag([1007.0, 1000.0, 1.0]), None, K_gt) is None
    assert bm.covered_3sigma(None, {"fx": 2.0}, K_gt) is None


def test_trust_parsing():
    assert bm.is_trusted(None) is None
    assert bm.is_trusted(True) is True
    assert bm.is_trusted("trusted") is True
    assert bm.is_trusted("untrusted") is False
    assert bm.is_trusted({"trusted": False, "reason": "std"}) is False
    report = {"cameras": {"1": {"calibration": {"std": {"fx": 1.0}, "trust": "untrusted"}}}}
    assert bm.trust_of(report) == "untrusted"
    assert bm.trust_of({"cameras": {"1": {"calibration": {}}}, "trusted": True}) is True
    assert bm.trust_of({"cameras": {"1": {"calibration": {}}}}) is None


def test_k_error_fields():
    e = bm.k_error_fields([[1010, 0, 503], [0, 990, 404], [0, 0, 1]], [[1000, 0, 500], [0, 1000, 400], [0, 0, 1]],
                          (1000, 800))
    assert e["f_err_pct"] == pytest.approx(1.0)
    assert e["fx_err_pct"] == pytest.approx(1.0) and e["fy_err_pct"] == pytest.approx(-1.0)
    assert e["pp_err_px"] == pytest.approx(5.0)


# ----------------------------------------------------------------------------------------------
# ground-truth layout
# ----------------------------------------------------------------------------------------------


def _write_scene(root: Path, K_txt: str, *, distortion_txt=None, cam_dist="0 0 0", names=("a.jpg", "b.jpg", "c.jpg")):
    (root / "images").mkdir(parents=True)
    (root / "gt" / "cameras").mkdir(parents=True)
    (root / "gt" / "K.txt").write_text(K_txt)
    if distortion_txt is not None:
        (root / "gt" / "distortion.txt").write_text(distortion_txt)
    for i, n in enumerate(names):
        (root / "images" / n).write_bytes(b"\xff\xd8not really a jpeg")
        (root / "gt" / "cameras" / f"{n}.camera").write_text(
            f"800 0 320\n0 810 240\n0 0 1\n{cam_dist}\n1 0 0\n0 1 0\n0 0 1\n{i} 0 0\n640 480\n")
    return root


def test_read_scene_plain(tmp_path):
    sc = bm.read_scene(_write_scene(tmp_path / "s", "800 0 320\n0 810 240\n0 0 1\n"))
    assert sc.name == "s" and sc.size == (640, 480) and sc.distortion is None and sc.k1_gt == 0.0
    np.testing.assert_allclose(sc.K_gt, [[800, 0, 320], [0, 810, 240], [0, 0, 1]])
    assert sorted(sc.gt) == ["a.jpg", "b.jpg", "c.jpg"]
    R, C, size = sc.gt["b.jpg"]
    np.testing.assert_allclose(C, [1, 0, 0])
    assert size == (640, 480)
    js = sc.to_json()
    assert js["num_images"] == 3 and js["distortion"] is None


def test_read_scene_strecha_duplicated_K(tmp_path):
    # Strecha's K.txt holds K, then K again on the same lines
    sc = bm.read_scene(_write_scene(tmp_path / "s", "800 0 320 \n0 810 240 \n0 0 1 800 0 320 \n0 810 240 \n0 0 1 \n"))
    assert sc.distortion is None
    assert sc.K_gt[1, 1] == 810


def test_read_scene_distortion_extra_line_in_K(tmp_path):
    sc = bm.read_scene(_write_scene(tmp_path / "s", "800 0 320\n0 810 240\n0 0 1\n-0.12 0.03\n"))
    assert sc.distortion == [-0.12, 0.03] and sc.k1_gt == -0.12


def test_read_scene_distortion_file(tmp_path):
    sc = bm.read_scene(_write_scene(tmp_path / "s", "800 0 320\n0 810 240\n0 0 1\n", distortion_txt="-0.2 0.05\n"))
    assert sc.distortion == [-0.2, 0.05]
    assert any("distortion.txt" in n for n in sc.notes)


def test_read_scene_distortion_file_with_model_name(tmp_path):
    sc = bm.read_scene(_write_scene(tmp_path / "s", "800 0 320\n0 810 240\n0 0 1\n",
                                    distortion_txt="RADIAL -0.15 0.02\n"))
    assert sc.distortion == [-0.15, 0.02]
    sc = bm.read_scene(_write_scene(tmp_path / "t", "800 0 320\n0 810 240\n0 0 1\n", distortion_txt="NONE\n"))
    assert sc.distortion is None
    sc = bm.read_scene(_write_scene(tmp_path / "u", "800 0 320\n0 810 240\n0 0 1\nRADIAL 0.06 0.01\n"))
    assert sc.distortion == [0.06, 0.01]


def test_parse_distortion():
    assert bm.parse_distortion("") == (None, None)
    assert bm.parse_distortion("NONE") == ("NONE", None)
    assert bm.parse_distortion("RADIAL -0.08 0") == ("RADIAL", [-0.08, 0.0])
    assert bm.parse_distortion("0 0 0") == (None, None)
    with pytest.raises(bm.BenchError):
        bm.parse_distortion("-0.1 RADIAL")


def test_read_scene_distortion_from_camera_files(tmp_path):
    sc = bm.read_scene(_write_scene(tmp_path / "s", "800 0 320\n0 810 240\n0 0 1\n", cam_dist="-0.1 0.01 0"))
    assert sc.distortion[:2] == [-0.1, 0.01]


def test_read_scene_errors(tmp_path):
    with pytest.raises(bm.BenchError):
        bm.read_scene(tmp_path / "missing")
    root = _write_scene(tmp_path / "s", "800 0\n0 810\n")
    with pytest.raises(bm.BenchError):
        bm.read_scene(root)


def test_camera_k1():
    class Cam:
        def __init__(self, name, params):
            self.model = type("M", (), {"name": name})()
            self.params = params

    assert bm.camera_k1(Cam("SIMPLE_RADIAL", [1, 2, 3, -0.1])) == -0.1
    assert bm.camera_k1(Cam("RADIAL", [1, 2, 3, -0.2, 0.1])) == -0.2
    assert bm.camera_k1(Cam("OPENCV", [1, 1, 2, 3, -0.3, 0, 0, 0])) == -0.3
    assert bm.camera_k1(Cam("PINHOLE", [1, 1, 2, 3])) is None


# ----------------------------------------------------------------------------------------------
# arguments and rendering
# ----------------------------------------------------------------------------------------------


def test_variants_and_argv(bp):
    assert bp.parse_variants(["fixed=--refine none", "auto="]) == {"screwcal-fixed": "--refine none",
                                                                   "screwcal-auto": ""}
    with pytest.raises(SystemExit):
        bp.parse_variants(["noequals"])
    assert bp.fix_argv(["--screwcal-args", "--refine none", "--seeds", "0"]) == [
        "--screwcal-args=--refine none", "--seeds", "0"]


def test_finalize_and_markdown(bp):
    rows = []
    for s in range(3):
        rows += [_row("x", m, s) for m in ("colmap_default", "colmap_pinhole_all", "viewgraph_global", "oracle")]
        rows.append(_row("x", "screwcal", s, center_err=0.5, K_before=[[1000, 0, 500], [0, 1000, 400], [0, 0, 1]],
                         std={"fx": 1.0, "fy": 1.0}, trusted=True))
    rows.append(_row("x", "screwcal-fixed", 0, ok=False))
    report = {"rows": rows, "scenes": {"x": {"K_gt": np.eye(3).tolist(), "size": [1000, 800], "num_images": 10}},
              "databases": {"x": {"features_s": 1.0, "matching_s": 2.0}}, "seeds": [0, 1, 2]}
    bp.finalize(report)
    assert "x|screwcal" in report["medians"]
    assert {r["method"] for r in report["ratios"]} == {"screwcal", "screwcal-fixed"}
    import json

    back = json.loads(bp.dump_report(report))
    assert back["rows"] == json.loads(json.dumps(rows)) and back["medians"] == json.loads(json.dumps(report["medians"]))
    md = bp.markdown(report)
    assert "## 1. Medians" in md and "⚠" in md and "**worse**" in md
    assert "| x | screwcal-fixed | 0 | boom |" in md


def test_build_database_defers_to_a_concurrent_builder(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    (images / "a.jpg").write_bytes(b"x")
    db = tmp_path / "db" / "database.db"
    db.parent.mkdir()
    (db.parent / "database.building.db").write_bytes(b"")  # another process's build, fresh
    with pytest.raises(bm.DatabaseBusy):
        bm.build_database(images, db, wait=False)
    # a finished cache entry with the right fingerprint is used as it is
    db.write_bytes(b"")
    db.with_suffix(".json").write_text(
        '{"fingerprint": "%s", "max_image_size": 1600, "features_s": 1.0}' % bm.image_fingerprint(images))
    assert bm.build_database(images, db, wait=False)["cached"] is True


def test_merge_bench_replace_keeps_the_baselines_and_swaps_the_rerun_method():
    spec = importlib.util.spec_from_file_location("merge_bench", _SCRIPT.parent / "merge_bench.py")
    mb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mb)
    base = {"scenes": {"x": {"K_gt": [[1000, 0, 500], [0, 1000, 400], [0, 0, 1]]}}, "seeds": [0],
            "rows": [_row("x", "colmap_default", 0, database_sha1="a"),
                     _row("x", "screwcal", 0, center_err=0.5, database_sha1="a")]}
    rerun = {"rows": [_row("x", "screwcal", 0, center_err=0.2, database_sha1="a")]}
    out = mb.append(base, [rerun], replace=True)
    got = {(r["method"], r["seed"]): r["center_err"] for r in out["rows"]}
    assert got == {("colmap_default", 0): 0.01, ("screwcal", 0): 0.2}
    with pytest.raises(ValueError, match="another database"):
        mb.append(base, [{"rows": [_row("x", "screwcal", 0, database_sha1="b")]}], replace=True)


def test_corner_crop_of_a_distorted_scene_keeps_K_and_the_distortion(tmp_path):
    cv2 = pytest.importorskip("cv2")
    root = _write_scene(tmp_path / "photos-barrel", "800 0 320\n0 810 240\n0 0 1\n", distortion_txt="RADIAL -0.08 0\n")
    rng = np.random.default_rng(0)
    for p in (root / "images").iterdir():
        cv2.imwrite(str(p), rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
    sc = bm.strecha_crop_scene(root, "corner", tmp_path / "cache")
    assert sc.name == "photos-barrel-corner" and sc.size == (427, 360) and sc.kind == "crop"
    assert sc.distortion == [-0.08, 0.0]  # coefficients on focal-normalised coordinates: a crop keeps them
    np.testing.assert_allclose(sc.K_gt, [[800, 0, 320], [0, 810, 240], [0, 0, 1]])  # a top-left crop keeps K
    im = cv2.imread(str(sc.image_dir / "a.jpg"))
    assert (im.shape[1], im.shape[0]) == (427, 360)


def test_camera_of_size_same_turned_downscaled_or_none():
    K = np.array([[800.0, 0.0, 320.0], [0.0, 810.0, 240.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(bm.camera_of_size(K, (640, 480), (640, 480)), K)
    turned = bm.camera_of_size(K, (640, 480), (480, 640))
    np.testing.assert_allclose(turned, [[810.0, 0.0, 480 - 1 - 240.0], [0.0, 800.0, 320.0], [0, 0, 1]])
    np.testing.assert_allclose(bm.camera_of_size(K, (640, 480), (320, 240)),
                               [[400.0, 0.0, 159.75], [0.0, 405.0, 119.75], [0, 0, 1]])
    assert bm.camera_of_size(K, (640, 480), (600, 480)) is None
    assert bm.camera_of_size(K, (640, 480), (320, 160)) is None


def test_best_baseline_ignores_reconstructions_of_under_half_the_method_s_images(bp):
    rows = [_row("x", "colmap_default", 0, center_err=0.05, rot_err_deg=0.30),
            _row("x", "colmap_pinhole_all", 0, registered=2, center_err=0.90, rot_err_deg=0.10),  # 2 of 10
            _row("x", "screwcal", 0, center_err=0.04, rot_err_deg=0.28),
            _row("y", "colmap_default", 0, registered=3, rot_err_deg=0.5),
            _row("y", "colmap_pinhole_all", 0, registered=3, rot_err_deg=0.2),
            _row("y", "viewgraph_global", 0, registered=10, rot_err_deg=9.0),
            _row("y", "screwcal", 0, registered=3, rot_err_deg=0.1)]
    med = bp.aggregate(rows)
    assert bp.best_baseline(med, "x", "rot_err_deg", min_registered=5) == ("colmap_default", 0.30)
    assert bp.best_baseline(med, "x", "rot_err_deg") == ("colmap_pinhole_all", 0.10)
    assert bp.best_baseline(med, "x", "rot_err_deg", min_registered=20) == ("colmap_pinhole_all", 0.10)  # none: all
    rr = {r["scene"]: r for r in bp.ratio_rows(med, "screwcal", ["x", "y"])}
    assert rr["x"]["rot_err_deg"]["best_baseline"] == "colmap_default"  # 2 images are under half of screwcal's 10
    # a method that registers 3 is compared with the baselines of 3 and more (the flag says it registered fewer)
    assert rr["y"]["rot_err_deg"]["best_baseline"] == "colmap_pinhole_all" and rr["y"]["registered"]["flag"]


def test_scene_camera_mode(tmp_path):
    assert bm.scene_camera_mode(tmp_path) == "per_size"  # no camera_mode.txt: one camera per image size
    (tmp_path / bm.CAMERA_MODE_FILE).write_text("per_image\n")
    assert bm.scene_camera_mode(tmp_path) == "per_image"
    (tmp_path / bm.CAMERA_MODE_FILE).write_text("per_folder")
    with pytest.raises(bm.BenchError, match="unknown camera mode 'per_folder'"):
        bm.scene_camera_mode(tmp_path)
