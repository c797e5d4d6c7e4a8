"""pycolmap's bundled zlib and the system's libz: the load order that aborts a process at its first compression
is detected, the package's own import order avoids it, and the pipeline skips its PNG rather than abort."""

from __future__ import annotations

import subprocess
import sys

import pytest

from colmap_screwcal import pipeline, zlib_order
from colmap_screwcal.options import PipelineOptions

_CORE = "/venv/site-packages/pycolmap/_core.cpython-311-x86_64-linux-gnu.so"
_LIBZ = "/usr/lib/x86_64-linux-gnu/libz.so.1"


@pytest.mark.parametrize("order, usable", [
    (["", "linux-vdso.so.1", _CORE, _LIBZ], False),  # libz loaded by pycolmap: its calls bind to pycolmap's zlib
    (["", _LIBZ, _CORE], True),                        # libz first (Python's zlib module)
    (["", _CORE], True),                               # no libz in the process
    (["", _LIBZ, "/venv/site-packages/numpy/_core/_multiarray_umath.so"], True),  # no pycolmap
    ([], True),                                        # load order unknown
])
def test_the_load_order_decides(order, usable):
    assert zlib_order.zlib_usable(order) is usable


def test_this_process_lists_its_libraries_in_load_order():
    names = zlib_order.loaded_libraries()
    if names is None:
        pytest.skip("no dl_iterate_phdr on this platform")
    assert names[0] == ""  # the executable itself comes first
    assert any("libz.so" in n for n in names) and zlib_order.zlib_usable(names)


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_importing_colmap_screwcal_first_keeps_compression_working():
    r = _python("import colmap_screwcal, pycolmap, zlib, os\n"
                "from colmap_screwcal.zlib_order import zlib_usable\n"
                "d = os.urandom(1 << 20); assert zlib.decompress(zlib.compress(d)) == d\n"
                "print(zlib_usable())")
    assert r.returncode == 0 and r.stdout.split() == ["True"], r.stderr[-500:]


def test_pycolmap_imported_first_is_detected():
    r = _python("import pycolmap\nfrom colmap_screwcal.zlib_order import zlib_usable\nprint(zlib_usable())")
    assert r.returncode == 0, r.stderr[-500:]
    if r.stdout.split() == ["True"]:
        pytest.skip("this pycolmap build does not load the system's libz itself")
    assert r.stdout.split() == ["False"]


def test_the_pipeline_skips_its_figure_with_a_warning_where_zlib_is_unusable(
        synthetic_database, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(zlib_order, "zlib_usable", lambda libraries=None: False)
    report = pipeline.run(PipelineOptions(database=synthetic_database.database_path, output=tmp_path / "out",
                                          verbosity=0, mapping=False))
    err = capsys.readouterr().err
    assert "calibration.png not drawn" in err and err.count("\n") == 1  # one line, also under -q
    assert report["figures"] == [] and "pycolmap imported before" in report["figures_skipped"]
    assert not (tmp_path / "out" / "calibration.png").exists()
