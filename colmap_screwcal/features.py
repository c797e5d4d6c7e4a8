"""Building a COLMAP database from a folder of images: SIFT extraction and exhaustive matching with pycolmap."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pycolmap

from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.image_coords import COLMAP_FOCAL_FACTOR

__all__ = ["CAMERA_MODES", "IMAGE_EXTENSIONS", "build_database", "image_size_groups", "list_images"]

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".ppm", ".pgm", ".pnm", ".webp"})
CAMERA_MODES = ("single", "per_folder", "per_image_size", "per_image")


def list_images(image_dir: str | os.PathLike) -> list[str]:
    """Image files under image_dir (recursively), as sorted '/'-separated paths relative to it."""
    root = Path(image_dir)
    names = []
    for dirpath, _dirnames, filenames in os.walk(root):
        for fn in filenames:
            if Path(fn).suffix.lower() in IMAGE_EXTENSIONS and not fn.startswith("."):
                names.append(Path(dirpath, fn).relative_to(root).as_posix())
    return sorted(names)


def image_size_groups(root: Path, names: list[str]) -> dict[tuple[int, int], list[str]]:
    """Group image names by (width, height), reading only the file headers."""
    from PIL import Image  # pillow comes with matplotlib

    groups: dict[tuple[int, int], list[str]] = {}
    for name in names:
        try:
            with Image.open(root / name) as im:
                size = (int(im.width), int(im.height))
        except Exception as exc:  # unreadable image: one line naming it
            raise ScrewcalError(f"cannot read image {root / name}: {' '.join(str(exc).split())}") from None
        groups.setdefault(size, []).append(name)
    return groups


def build_database(
    image_dir: str | os.PathLike,
    database_path: str | os.PathLike,
    *,
    camera_mode: str = "per_image_size",
    max_num_features: int = 8192,
    max_image_size: int = 3200,
    num_threads: int = 2,
) -> Path:
    """Create a new COLMAP database: SIFT features (CPU) and exhaustive matching with geometric verification.

    Cameras start as COLMAP's default guess: model SIMPLE_RADIAL, focal length from EXIF or
    1.2·max(width, height), principal point at the image centre. ``camera_mode``:

    * ``"single"``: one camera for all images (``pycolmap.CameraMode.SINGLE``);
    * ``"per_folder"``: one camera per sub-folder (``CameraMode.PER_FOLDER``);
    * ``"per_image_size"``: one camera per distinct (width, height): features are extracted group by group,
      each with ``CameraMode.SINGLE`` and its own ``image_names`` list, so each group gets its own camera;
    * ``"per_image"``: one camera per image (``CameraMode.PER_IMAGE``).

    Returns the database path. Raises ScrewcalError for a missing folder, a folder without images, an
    unknown camera_mode or an existing database file (it is never overwritten). On failure the partly
    written database is removed.
    """
    root = Path(image_dir)
    db_path = Path(database_path)
    if camera_mode not in CAMERA_MODES:
        raise ScrewcalError(f"unknown camera_mode {camera_mode!r}: use one of {', '.join(CAMERA_MODES)}")
    if not root.is_dir():
        raise ScrewcalError(f"image folder not found: {root}")
    names = list_images(root)
    if not names:
        raise ScrewcalError(f"no images in {root} (looked for {', '.join(sorted(IMAGE_EXTENSIONS))})")
    if db_path.exists():
        raise ScrewcalError(f"database already exists: {db_path} (remove it or choose another path)")
    if not db_path.parent.is_dir():
        raise ScrewcalError(f"folder of the database does not exist: {db_path.parent}")
    if not os.access(db_path.parent, os.W_OK | os.X_OK):
        raise ScrewcalError(f"cannot write to directory {db_path.parent}: permission denied")
    for n, what in ((max_num_features, "max_num_features"), (max_image_size, "max_image_size"), (num_threads, "num_threads")):
        if int(n) <= 0:
            raise ScrewcalError(f"{what} must be positive, got {n}")

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    reader.default_focal_length_factor = COLMAP_FOCAL_FACTOR
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    extraction.num_threads = int(num_threads)
    extraction.max_image_size = int(max_image_size)
    extraction.sift.max_num_features = int(max_num_features)
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    matching.num_threads = int(num_threads)
    verification = pycolmap.TwoViewGeometryOptions()

    modes = {
        "single": pycolmap.CameraMode.SINGLE,
        "per_folder": pycolmap.CameraMode.PER_FOLDER,
        "per_image": pycolmap.CameraMode.PER_IMAGE,
        "per_image_size": pycolmap.CameraMode.SINGLE,
    }
    if camera_mode == "per_image_size":
        batches = list(image_size_groups(root, names).values())
    else:
        batches = [names]

    try:
        for batch in batches:
            log.info("extracting SIFT features of %d image(s) from %s", len(batch), root)
            pycolmap.extract_features(
                database_path=str(db_path),
                image_path=str(root),
                image_names=batch,
                camera_mode=modes[camera_mode],
                reader_options=reader,
                extraction_options=extraction,
                device=pycolmap.Device.cpu,
            )
        with pycolmap.Database.open(str(db_path)) as db:
            num_images = db.num_images()
        if num_images == 0:
            raise ScrewcalError(f"no readable images in {root}")
        if num_images >= 2:
            log.info("exhaustive matching of %d images", num_images)
            pycolmap.match_exhaustive(
                database_path=str(db_path),
                matching_options=matching,
                verification_options=verification,
                device=pycolmap.Device.cpu,
            )
    except BaseException as exc:
        for suffix in ("", "-wal", "-shm", "-journal"):
            try:
                Path(str(db_path) + suffix).unlink()
            except OSError:
                pass
        if isinstance(exc, ScrewcalError):
            raise
        if isinstance(exc, Exception):
            raise ScrewcalError(f"feature extraction or matching failed: {' '.join(str(exc).split())}") from None
        raise
    return db_path
