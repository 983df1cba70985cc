"""Issue 28, "Camera and canonical warp": numbers no camera has, cameras the canonical frame
cannot serve, hostile calibration files, EXIF orientation and right views of another size are
refused with one ``error:`` line (or handled), in the CLI and in the functions uploads call."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from test_bad_input import assert_one_error_line, run_svs

from svs_model.camera import Camera, resolve_camera
from svs_model.canonical import _grow, canonical_camera, canonical_warp, check_warp
from svs_model.errors import SVSError
from svs_model.io_utils import read_image_rgb, write_image_rgb

KITTI_CAM_TO_CAM = """S_rect_02: 1.242000e+03 3.750000e+02
R_rect_00: {r}
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: {p3}
"""
R_RECT_KITTI = ("9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 "
                "7.402527e-03 4.351614e-03 9.999631e-01")
P3_KITTI = ("7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 "
            "2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03")


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    root = tmp_path_factory.mktemp("camera_hardening")
    img = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    write_image_rgb(root / "photo.png", img)
    return root


@pytest.mark.parametrize("args, message", [
    (["--fx", "800", "--baseline", "0.5", "--cx", "1e300"], "not a plausible principal point"),
    (["--fx", "1", "--baseline", "1", "--cx", "1e308"], "not a plausible principal point"),
    (["--fx", "800", "--baseline", "0.5", "--cy", "-1e7"], "not a plausible principal point"),
    (["--fx", "1", "--baseline", "1"], "% of the photo would reach"),
    (["--fx", "1e6", "--baseline", "0.001"], "would shrink to"),
    (["--fx", "721", "--fy", "1", "--baseline", "0.5"], "% of the photo would reach"),
], ids=["cx 1e300", "cx 1e308 fx 1", "cy -1e7", "fx 1", "fx 1e6", "fy 1"])
def test_predict_refuses_cameras_the_network_cannot_use(photo, args, message):
    r = run_svs(["predict", "photo.png", "--out", "out", *args], cwd=photo)
    assert_one_error_line(r, message)
    assert not (photo / "out").exists() or not any((photo / "out").iterdir())


def test_the_resolver_uploads_call_refuses_huge_numbers():
    with pytest.raises(SVSError, match="principal point"):
        resolve_camera(1024, 768, fx=800, baseline_m=0.5, cx=1e300)
    with pytest.raises(SVSError, match="must be a number"):
        resolve_camera(1024, 768, fx=10 ** 400, baseline_m=0.5)


def test_grow_and_the_warp_stay_finite():
    assert _grow(math.inf, 64, 1920) == 1920  # math.ceil(inf) raised OverflowError
    cam = Camera(1.0, 1.0, 1e308, 0.0, 1.0, 1242, 375)  # past the resolver: the warp itself refuses
    with pytest.raises(SVSError):
        check_warp(canonical_warp(cam, canonical_camera(640, 192), extend=True))


def test_a_kitti_like_camera_and_a_phone_photo_pass_the_warp_checks():
    canon = canonical_camera(640, 192)
    for cam in (resolve_camera(1242, 375).camera, resolve_camera(4000, 3000, exif_focal_35mm=26).camera,
                resolve_camera(4000, 3000, exif_focal_35mm=13).camera):
        warp = check_warp(canonical_warp(cam, canon, extend=True))
        assert warp.kept_share() > 0.99


@pytest.mark.parametrize("content, message", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"fx": 1' + "0" * 400 + ', "fy": 700, "cx": 600, "cy": 180, "baseline_m": 0.5, "width": 1242, '
     '"height": 375}', "not a plausible number"),
    ('{"fx": 700, "fy": 700, "cx": 1e300, "cy": 180, "baseline_m": 0.5, "width": 1242, "height": 375}',
     "not a plausible principal point"),
], ids=["deep", "400 digits", "cx 1e300"])
def test_hostile_camera_json_is_one_error_line(photo, content, message):
    (photo / "bad.json").write_text(content)
    r = run_svs(["predict", "photo.png", "--out", "out", "--calib", "bad.json"], cwd=photo)
    assert_one_error_line(r, message)
    from svs_viz.explorer.state import calibration_camera  # the explorer's calibration upload

    with pytest.raises(SVSError, match=message):
        calibration_camera("bad.json", content.encode(), photo)


@pytest.mark.parametrize("r_rect, p3, message", [
    (R_RECT_KITTI, P3_KITTI.replace("0.000000e+00 0.000000e+00 1.000000e+00", "1.000000e-01 0.000000e+00 "
                                    "9.950000e-01"), "rotation or skew"),
    (R_RECT_KITTI, P3_KITTI.replace("2.199936e+00", "8.000000e+01"), "offset"),
    ("2 0 0 0 2 0 0 0 2", P3_KITTI, "not a rotation"),
], ids=["rotated P_rect_03", "vertically offset", "R_rect_00 not a rotation"])
def test_unrectified_kitti_calibration_is_refused(tmp_path, r_rect, p3, message):
    from svs_model.data.calib import camera_from_calib

    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text(KITTI_CAM_TO_CAM.format(r=r_rect, p3=p3))
    with pytest.raises(SVSError, match=message):
        camera_from_calib(path, 1242, 375)


def test_kittis_own_calibration_passes(tmp_path):
    from svs_model.data.calib import camera_from_calib

    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text(KITTI_CAM_TO_CAM.format(r=R_RECT_KITTI, p3=P3_KITTI))
    assert camera_from_calib(path, 1242, 375).baseline_m == pytest.approx(0.5327, abs=1e-4)


def test_exif_orientation_is_applied(tmp_path):
    from PIL import Image

    a = np.zeros((40, 64, 3), np.uint8)
    a[:10] = 255  # a white top band, stored
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # "rotate 90 degrees clockwise to view"
    buf = io.BytesIO()
    im.save(buf, "JPEG", exif=exif.tobytes(), quality=95)
    (tmp_path / "portrait.jpg").write_bytes(buf.getvalue())
    got = read_image_rgb(tmp_path / "portrait.jpg")
    assert got.shape == (64, 40, 3)  # upright: portrait
    assert got[:, -10:].mean() > 200 and got[:, :20].mean() < 50  # the band is now on the right


def test_right_view_of_another_size_is_refused_by_view_and_log(photo):
    from svs_viz.frames import CameraSpec, FrameSource, load_frame

    small = np.zeros((300, 1000, 3), np.uint8)
    write_image_rgb(photo / "right_small.png", small)
    with pytest.raises(SVSError, match="right view is 1000x300"):
        load_frame(FrameSource(photo / "photo.png", photo / "right_small.png"), CameraSpec())
    r = run_svs(["log", "photo.png", "--right", "right_small.png", "--rrd", "out.rrd"], cwd=photo)
    assert_one_error_line(r, "right view is 1000x300")
    assert not (photo / "out.rrd").exists()


def test_camera_json_roundtrip_of_the_intrinsics_file(tmp_path):
    """The intrinsics JSON beside an export reads back as a camera.json (--calib)."""
    from svs_model.camera import write_intrinsics_json

    resolved = resolve_camera(1024, 768, exif_focal_35mm=26)
    path = write_intrinsics_json(tmp_path / "x.intrinsics.json", resolved)
    d = json.loads(path.read_text())
    assert d["source"] == "exif" and d["detail"].startswith("EXIF 26 mm")
    again = resolve_camera(1024, 768, calib=path)
    assert again.camera == resolved.camera and again.source == "calibration"


def test_full_resolution_outputs_take_memory_by_blocks():
    """A 49 MP photo's outputs took 6.5 GB (float64 temporaries of the colours and the depth,
    ~100 and ~36 bytes a pixel); in blocks of rows they stay near the outputs' own size."""
    import tracemalloc

    from svs_model.colormaps import colorize_disparity
    from svs_model.geometry import disparity_to_depth

    disp = np.random.default_rng(0).uniform(0, 100, (2000, 2000)).astype(np.float32)  # 4 MP
    for fn, out_bytes in ((lambda: colorize_disparity(disp), 3),
                          (lambda: disparity_to_depth(disp, 700.0, 0.5), 4)):
        tracemalloc.start()
        fn()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < (out_bytes + 16) * disp.size, peak / disp.size  # was ~100 and ~36 more
