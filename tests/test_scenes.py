"""Benchmark scene families (colmap_screwcal.research.scenes): layout, renderer geometry, distortion, camera layouts."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from colmap_screwcal.research import scenes
from colmap_screwcal.research.evaluation import read_strecha_camera, read_strecha_ground_truth

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

SYNTHETIC = ["orbit", "orbit-long", "facade", "forward", "forward-straight", "courtyard", "nadir", "nadir-flat"]


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """Every synthetic family's reduced scene, written once: {scene name: info dict}."""
    out = tmp_path_factory.mktemp("scenes")
    infos = {}
    for fam in SYNTHETIC:
        for d in scenes.make_scene(fam, out, reduced=True):
            infos[d["name"]] = d
    return infos


def _axes_spread(scene_dir: Path) -> float:
    """Max distance of the optical axes (from the written gt) to their least-squares common point."""
    _, gt = read_strecha_ground_truth(scene_dir)
    A = np.zeros((3, 3))
    b = np.zeros(3)
    lines = []
    for R_wc, C, _ in gt.values():
        d = R_wc[:, 2] / np.linalg.norm(R_wc[:, 2])
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ C
        lines.append((C, P))
    X = np.linalg.lstsq(A, b, rcond=None)[0]
    return max(np.linalg.norm(P @ (X - C)) for C, P in lines)


def test_reduced_families_are_read_by_the_gt_reader(reduced):
    expected = {"orbit", "orbit-barrel", "orbit-long", "facade", "facade-crop", "facade-barrel", "facade-barrel-crop", "forward", "forward-barrel",
                "forward-straight", "courtyard", "courtyard-crop", "nadir", "nadir-barrel", "nadir-flat"}
    assert expected <= set(reduced)
    for name, d in reduced.items():
        scene = Path(d["dir"])
        K, gt = read_strecha_ground_truth(scene)
        images = sorted(p.name for p in (scene / "images").iterdir())
        assert sorted(gt) == images and len(images) == d["images"] >= 3
        for n in images:
            im = cv2.imread(str(scene / "images" / n))
            assert (im.shape[1], im.shape[0]) == tuple(d["size"]) == gt[n][2]
            Kc, _, _, _ = read_strecha_camera(scene / "gt" / "cameras" / f"{n}.camera")
            np.testing.assert_allclose(Kc, K)
            dist_line = (scene / "gt" / "cameras" / f"{n}.camera").read_text().splitlines()[3].split()
            assert len(dist_line) == 3 and float(dist_line[2]) == 0.0
        dist = (scene / "gt" / "distortion.txt").read_text().split()
        if name.endswith(("-barrel", "-barrel-crop")):
            assert dist == ["RADIAL", "-0.08", "0"] and float(dist_line[0]) == -0.08
        else:
            assert dist == ["NONE"] and float(dist_line[0]) == 0.0
        assert K[0, 0] == K[1, 1] and K[0, 1] == 0.0
        assert len((scene / "gt" / "README.txt").read_text().strip().splitlines()) == 1
    # no holes: the renderer reports the background fraction of each image
    for fam in ("orbit", "facade", "courtyard"):
        assert reduced[fam]["background_fraction_max"] < 1e-3
    assert reduced["forward"]["background_fraction_max"] < 0.1  # some sky at the end of the street


def _max_heading_change_deg(scene_dir: Path) -> float:
    """The largest angle between the first camera's optical axis and any other's (from the written gt)."""
    _, gt = read_strecha_ground_truth(scene_dir)
    axes = [R_wc[:, 2] / np.linalg.norm(R_wc[:, 2]) for R_wc, _, _ in (gt[n] for n in sorted(gt))]
    return max(float(np.degrees(np.arccos(np.clip(axes[0] @ a, -1, 1)))) for a in axes)


def test_the_straight_drive_has_no_turn_and_the_street_has_one(reduced):
    assert _max_heading_change_deg(Path(reduced["forward-straight"]["dir"])) < 1.5  # the jitter only
    assert _max_heading_change_deg(Path(reduced["forward"]["dir"])) > 8.0  # the 12° turn


@pytest.mark.parametrize("full_name, crop_name", [("facade", "facade-crop"), ("facade-barrel", "facade-barrel-crop")])
def test_crop_keeps_K_and_is_the_top_left_corner(reduced, full_name, crop_name):
    full, crop = Path(reduced[full_name]["dir"]), Path(reduced[crop_name]["dir"])
    K, _ = read_strecha_ground_truth(full)
    Kc, gtc = read_strecha_ground_truth(crop)
    np.testing.assert_array_equal(K, Kc)
    w, h = next(iter(gtc.values()))[2]
    W, H = reduced[full_name]["size"]
    assert (w, h) == (round(2 * W / 3), round(3 * H / 4))
    a = cv2.imread(str(full / "images" / "0000.jpg")).astype(float)[:h, :w]
    b = cv2.imread(str(crop / "images" / "0000.jpg")).astype(float)
    assert np.abs(a - b).mean() < 3.0  # the same pixels up to JPEG re-encoding


def test_optical_axes_orbit_common_point_others_not(reduced):
    assert _axes_spread(Path(reduced["orbit"]["dir"])) < 1e-9
    assert _axes_spread(Path(reduced["orbit-barrel"]["dir"])) < 1e-9
    assert _axes_spread(Path(reduced["orbit-long"]["dir"])) < 1e-9
    assert _axes_spread(Path(reduced["facade"]["dir"])) > 0.1
    assert _axes_spread(Path(reduced["forward"]["dir"])) > 0.01
    assert _axes_spread(Path(reduced["courtyard"]["dir"])) > 0.1


def test_the_drone_survey_looks_straight_down_from_parallel_axes(reduced):
    """nadir: every optical axis within the attitude jitter of straight down (near-parallel axes: a critical motion),
    the heading turned with the flight line, the altitude as asked."""
    _, gt = read_strecha_ground_truth(Path(reduced["nadir"]["dir"]))
    for R_wc, C, _ in gt.values():
        axis = R_wc[:, 2] / np.linalg.norm(R_wc[:, 2])
        assert np.degrees(np.arccos(-axis[2])) < 2.0 * np.sqrt(2) + 1e-9  # the default 2° jitter per tilt axis
        assert abs(C[2] - 60.0) <= 1.0
    assert _axes_spread(Path(reduced["nadir"]["dir"])) > 10.0  # parallel: no common point
    infos = scenes.nadir(Path(reduced["nadir"]["dir"]).parent / "two", strips=2, per_strip=2, image_size=(160, 120),
                         supersample=1, n_buildings=2, barrel_k1=None)
    _, gt2 = read_strecha_ground_truth(Path(infos[0]["dir"]))
    right = {n: R_wc[:, 0] for n, (R_wc, _, _) in gt2.items()}
    # the second line is flown the other way: the image's x axis (right) turns by ~180° about the vertical
    assert np.degrees(np.arccos(np.clip(right["0000.jpg"] @ right["0002.jpg"], -1, 1))) > 170.0


def _disc_scene(X_tex=(0.37, 0.61)):
    """A 2 x 1.5 m dark plane with one small bright disc at texture position X_tex; its 3-D centre."""
    tw, th = 800, 600
    tex = np.full((th, tw, 3), 30, np.uint8)
    a, b = X_tex[0] * tw - 0.5, X_tex[1] * th - 0.5  # texel array position of the point (s, t) = X_tex
    cv2.circle(tex, (int(round(a * 256)), int(round(b * 256))), 6 * 256, (255, 255, 255), -1, cv2.LINE_AA, 8)
    rect = scenes.Rect([-1.0, 0.5, -0.75], [2.0, 0.0, 0.2], [0.0, 0.3, 1.5], tex)
    return rect, rect.point(*X_tex)


def _find_disc(img: np.ndarray, near: np.ndarray, win: int = 10) -> np.ndarray:
    """Intensity centroid (COLMAP pixels) of the bright disc within +-win px of ``near`` (plane all around)."""
    c0, r0 = int(near[0]), int(near[1])
    g = img.astype(float).mean(axis=2)[r0 - win: r0 + win + 1, c0 - win: c0 + win + 1]
    assert np.median(g) < 40  # the dark plane surrounds the window
    g = np.clip(g - 30.0, 0, None)
    g[g < 10] = 0
    r, c = np.nonzero(g)
    assert len(r) >= 4
    wts = g[r, c]
    return np.array([np.sum(wts * c) / wts.sum() + c0 - win + 0.5, np.sum(wts * r) / wts.sum() + r0 - win + 0.5])


def test_rendered_disc_is_where_the_ground_truth_projects_it(tmp_path):
    rect, X = _disc_scene()
    K = np.array([[300.0, 0.0, 171.0], [0.0, 300.0, 113.0], [0.0, 0.0, 1.0]])
    C = np.array([0.6, -2.6, 0.4])
    cam = scenes.Camera(K, scenes.look_at(C, X + [1.1, 0.0, -0.7], 7.0), C, (320, 240))
    variants = [scenes.SceneVariant("plain", "disc"), scenes.SceneVariant("barrel", "disc", dist=(-0.15, 0.02))]
    scenes.write_scene(tmp_path, [rect], [cam], variants, supersample=2, ext=".png")
    for name in ("plain", "barrel"):
        Kg, gt = read_strecha_ground_truth(tmp_path / name)
        R_wc, Cg, size = gt["0000.png"]
        x = Kg @ (R_wc.T @ (X - Cg))
        uv = x[:2] / x[2]
        if name == "barrel":
            uv_u = uv
            uv = scenes.distort_pixels(uv, Kg, -0.15, 0.02)
            assert np.linalg.norm(uv - uv_u) > 2.0  # the distortion moves the disc noticeably
        img = cv2.imread(str(tmp_path / name / "images" / "0000.png"))
        err = np.linalg.norm(_find_disc(img, uv) - uv)
        assert err < 0.3, (name, err)
    # the rectangle's corners project where the rendering stops showing texture
    _, mask = scenes.render_view([rect], cam, 2, return_coverage=True)
    uv_c, _ = cam.project(rect.corners)
    for u, v in uv_c:
        if 2 <= u < 318 and 2 <= v < 238:
            inside = ~mask[int(v) - 2: int(v) + 3, int(u) - 2: int(u) + 3]
            assert 0 < inside.sum() < 25  # a corner pixel neighbourhood is part plane, part background


@pytest.mark.parametrize("k1,k2", [(-0.08, 0.0), (0.06, 0.01), (-0.15, 0.02)])
def test_distortion_round_trip_is_exact(k1, k2):
    K = np.array([[1380.0, 0.0, 760.0], [0.0, 1382.0, 503.0], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.linspace(0, 1536, 41), np.linspace(0, 1024, 31))
    grid = np.stack([u, v], -1)
    back = scenes.undistort_pixels(scenes.distort_pixels(grid, K, k1, k2), K, k1, k2)
    assert np.abs(back - grid).max() < 1e-6
    fwd = scenes.distort_pixels(scenes.undistort_pixels(grid, K, k1, k2), K, k1, k2)
    assert np.abs(fwd - grid).max() < 1e-6
    # COLMAP's RADIAL convention: x_d = x_u (1 + k1 r^2 + k2 r^4) on focal-normalised coordinates
    x = np.array([0.3, -0.2])
    r2 = x @ x
    np.testing.assert_allclose(scenes.distort_normalized(x, k1, k2), x * (1 + k1 * r2 + k2 * r2 * r2))


def test_distorted_photo_copies(tmp_path):
    src = SHARED_DATA / "herzjesu-P8"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    infos = scenes.make_scene("herzjesu-P8", tmp_path, reduced=True)
    assert {d["name"] for d in infos} == {"herzjesu-P8-barrel", "herzjesu-P8-pincushion", "herzjesu-P8-barrel-strong"}
    K0, gt0 = read_strecha_ground_truth(src)
    for d in infos:
        K, gt = read_strecha_ground_truth(d["dir"])
        np.testing.assert_allclose(K[:2], (np.diag([1 / 8, 1 / 8, 1]) @ K0)[:2] + [[0, 0, 1 / 16 - 0.5], [0, 0, 1 / 16 - 0.5]])
        assert len(gt) == 2
        for n, (R, C, size) in gt.items():
            assert size == (384, 256)
            np.testing.assert_allclose(R, gt0[n][0])
            np.testing.assert_allclose(C, gt0[n][1])
        k1, k2 = (float(v) for v in (Path(d["dir"]) / "gt" / "distortion.txt").read_text().split()[1:])
        assert (k1, k2) == scenes.DISTORTION_VARIANTS[d["name"][len("herzjesu-P8-"):]]
        assert "downscaled 8x" in (Path(d["dir"]) / "gt" / "README.txt").read_text()


def test_distorted_street_copy_keeps_native_size_and_k(tmp_path):
    """The KITTI drive through a lens: a size that is no integer multiple of the target keeps its pixels and K."""
    src = SHARED_DATA / "kitti-seq1"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    infos = scenes.make_scene("kitti-seq1", tmp_path, reduced=True, variants={"barrel": (-0.08, 0.0)})
    assert [d["name"] for d in infos] == ["kitti-seq1-barrel"]
    K0, _ = read_strecha_ground_truth(src)
    K, gt = read_strecha_ground_truth(infos[0]["dir"])
    np.testing.assert_allclose(K, K0)
    assert {size for _, _, size in gt.values()} == {(1226, 370)}
    assert (Path(infos[0]["dir"]) / "gt" / "distortion.txt").read_text().split()[1:] == ["-0.08", "0"]


def test_rotate_camera_90_is_exact():
    rng = np.random.default_rng(0)
    K = np.array([[1380.0, 0.0, 760.3], [0.0, 1384.0, 503.7], [0.0, 0.0, 1.0]])
    W, H = 1536, 1024
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R_wc = Q * np.sign(np.linalg.det(Q))  # a proper rotation
    C = np.array([0.1, 0.2, -3.0])
    Kr, Rr, size = scenes.rotate_camera_90(K, R_wc, (W, H))
    assert size == (H, W)
    X = rng.uniform(-1, 1, (20, 3))
    uv = (K @ (R_wc.T @ (X - C).T)).T
    uv = uv[:, :2] / uv[:, 2:]
    uvr = (Kr @ (Rr.T @ (X - C).T)).T
    uvr = uvr[:, :2] / uvr[:, 2:]
    # cv2.ROTATE_90_CLOCKWISE: (u, v) -> (H - 1 - v, u)
    np.testing.assert_allclose(uvr, np.stack([H - 1 - uv[:, 1], uv[:, 0]], axis=1), atol=1e-9)
    img = np.arange(12, dtype=np.uint8).reshape(3, 4)  # H=3, W=4: the pixel convention of cv2.rotate itself
    rot = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
    assert rot[1, 3 - 1 - 0] == img[0, 1]  # (u, v) = (1, 0) -> (H - 1 - v, u) = (2, 1)


def test_portrait_copy_turns_one_photograph(tmp_path):
    src = SHARED_DATA / "herzjesu-P8"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    (info,) = scenes.make_scene("portrait", tmp_path, reduced=True)
    K, gt = read_strecha_ground_truth(info["dir"])
    sizes = sorted(size for _, _, size in gt.values())
    assert sizes == [(2048, 3072), (3072, 2048), (3072, 2048)]
    turned = next(n for n, (_, _, size) in gt.items() if size == (2048, 3072))
    assert cv2.imread(str(Path(info["dir"]) / "images" / turned)).shape[:2] == (3072, 2048)


def test_downscale_K_maps_projections_with_the_pixels():
    # a point projecting to pixel centre x in the full image lands at (x + 0.5) / f - 0.5 after a box downscale
    K = np.array([[1000.0, 2.0, 640.3], [0.0, 1010.0, 480.7], [0.0, 0.0, 1.0]])
    X = np.array([0.3, -0.2, 2.0])
    x_full = (K @ X)[:2] / X[2]
    Ks = scenes.downscale_K(K, 4)
    np.testing.assert_allclose((Ks @ X)[:2] / X[2], (x_full + 0.5) / 4 - 0.5, atol=1e-12)
    np.testing.assert_array_equal(scenes.downscale_K(K, 1), K)
    with pytest.raises(scenes.ScrewcalError):
        scenes.downscale_K(K, 1.5)


def test_mixed_copy_downscales_every_second_photograph(tmp_path):
    src = SHARED_DATA / "fountain-P11"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    (info,) = scenes.make_scene("mixed", tmp_path, reduced=True, source="fountain-P11")
    K, gt = read_strecha_ground_truth(info["dir"])
    sizes = [gt[n][2] for n in sorted(gt)]
    assert sizes == [(3072, 2048), (1536, 1024), (3072, 2048), (1536, 1024)]
    n = sorted(gt)[1]
    Kn, R, C, size = read_strecha_camera(Path(info["dir"]) / "gt" / "cameras" / f"{n}.camera")
    np.testing.assert_allclose(Kn, scenes.downscale_K(K, 2), atol=1e-3)  # 6 significant digits in the file
    assert cv2.imread(str(Path(info["dir"]) / "images" / n)).shape[:2] == (1024, 1536)


def test_exif_copies_carry_the_focal_prior_colmap_reads(tmp_path):
    import pycolmap

    src = SHARED_DATA / "herzjesu-P8"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    full, corner = scenes.make_scene("exif", tmp_path, reduced=True, source="herzjesu-P8")
    K, gt = read_strecha_ground_truth(src)
    assert full["exif_35mm"] == scenes.exif_35mm_focal(K[0, 0], (3072, 2048)) == 32
    n = sorted(gt)[0]
    for info, size in ((full, (3072, 2048)), (corner, (2048, 1536))):
        bitmap = pycolmap.Bitmap.read(str(Path(info["dir"]) / "images" / n), True)
        assert (bitmap.width, bitmap.height) == size
        assert bitmap.exif_focal_length() == pytest.approx(scenes.exif_prior_px(32, size), rel=1e-9)
    # the full copy's pixels are the original's (the EXIF segment inserted, nothing re-encoded)
    np.testing.assert_array_equal(cv2.imread(str(Path(full["dir"]) / "images" / n)), cv2.imread(str(src / "images" / n)))
    assert scenes.exif_prior_px(32, (3072, 2048)) == pytest.approx(K[0, 0], rel=0.011)  # the rounding: 1.0 %
    assert scenes.exif_prior_px(32, (2048, 1536)) / K[0, 0] == pytest.approx(0.686, abs=0.001)  # the crop: wrong
    Kc, _, _, size = read_strecha_camera(Path(corner["dir"]) / "gt" / "cameras" / f"{n}.camera")
    Kn, _, _, _ = read_strecha_camera(src / "gt" / "cameras" / f"{n}.camera")
    assert size == (2048, 1536)
    np.testing.assert_allclose(Kc, Kn, atol=1e-3)  # the top-left corner: K unchanged
    with pytest.raises(scenes.ScrewcalError):
        scenes.with_exif_focal(b"\x89PNG....", 32)


def test_zoom_copy_magnifies_some_photographs_about_the_centre(tmp_path):
    src = SHARED_DATA / "fountain-P11"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    (info,) = scenes.make_scene("zoom", tmp_path, reduced=True, source="fountain-P11")
    d = Path(info["dir"])
    assert (d / "camera_mode.txt").read_text().strip() == "per_image"
    names = sorted(p.name for p in (d / "images").iterdir())
    assert len(names) == 3
    m = 1 / 0.85
    for i, n in enumerate(names):
        Kz, _, _, size = read_strecha_camera(d / "gt" / "cameras" / f"{n}.camera")
        Kn, _, _, _ = read_strecha_camera(src / "gt" / "cameras" / f"{n}.camera")
        if i != 2:  # reduced: the third photograph only is magnified
            assert (d / "images" / n).read_bytes() == (src / "images" / n).read_bytes()
            np.testing.assert_allclose(Kz, Kn, atol=1e-6)
            continue
        c = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2])
        np.testing.assert_allclose(Kz[:2, :2], m * Kn[:2, :2], rtol=1e-6)
        np.testing.assert_allclose(Kz[:2, 2], c + m * (Kn[:2, 2] - c), atol=1e-3)
        # the image at x' is the source at c + (x' - c) / m: a 96 px window, resampled so, correlates; unzoomed not
        a = cv2.imread(str(d / "images" / n), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        b = cv2.imread(str(src / "images" / n), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        gx, gy = np.meshgrid(np.arange(1650, 1746, dtype=np.float32), np.arange(1150, 1246, dtype=np.float32))

        def ncc(scale):
            ref = cv2.remap(b, (c[0] + (gx - c[0]) / scale).astype(np.float32),
                            (c[1] + (gy - c[1]) / scale).astype(np.float32), cv2.INTER_LINEAR)
            win = a[1150:1246, 1650:1746]
            u, v = win - win.mean(), ref - ref.mean()
            return float((u * v).sum() / np.sqrt((u * u).sum() * (v * v).sum()))

        assert ncc(m) > 0.95 and ncc(1.0) < 0.8, (ncc(m), ncc(1.0))
    with pytest.raises(scenes.ScrewcalError):
        scenes.make_scene("zoom", tmp_path, reduced=True, source="fountain-P11", magnification=0)


def test_lens_range_copies_are_the_distorted_copies_with_their_own_lenses(tmp_path):
    src = SHARED_DATA / "herzjesu-P8"
    if not (src / "gt" / "K.txt").is_file():
        pytest.skip(f"no real photographs at {src}")
    infos = scenes.make_scene("lens-range", tmp_path, reduced=True, sources=("herzjesu-P8",))
    assert {d["name"] for d in infos} == {"herzjesu-P8-barrel-mild", "herzjesu-P8-barrel-wide"}
    for d in infos:
        k1, k2 = (float(v) for v in (Path(d["dir"]) / "gt" / "distortion.txt").read_text().split()[1:])
        assert (k1, k2) == scenes.LENS_RANGE_VARIANTS[d["name"][len("herzjesu-P8-"):]]
        assert len(read_strecha_ground_truth(d["dir"])[1]) == 2
