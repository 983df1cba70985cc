"""One camera for one photo in every command (issue 26): ``svs predict``, ``svs view``'s frame,
``svs log``'s recording, ``svs export``'s cloud and an explorer upload give the identical
disparity and depth for an uncalibrated photo, and again with a calibration file; each says
where its camera came from. The shipped default (a canonical-camera model) is the one whose
frame depends on the camera, so it runs here."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from svs_model.camera import ResolvedCamera, assumed_camera, exif_focal_35mm, resolve_camera
from svs_model.cli.main import app
from svs_model.io_utils import load_npy, write_image_rgb

W, H = 1024, 768  # a photo's shape: the canonical frame grows past the 640x192 window
runner = CliRunner()


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    from svs_model.synth.scene import render_scene

    root = tmp_path_factory.mktemp("one_camera")
    path = root / "photo.png"
    write_image_rgb(path, render_scene(26_001, W, H).left)
    calib = root / "camera.json"  # a camera unlike the assumed one: longer focal, off-centre
    calib.write_text(json.dumps({"fx": 900.0, "fy": 900.0, "cx": 530.0, "cy": 360.0, "baseline_m": 0.3,
                                 "width": W, "height": H}))
    return root, path, calib


@pytest.fixture(scope="module")
def pipeline():
    from svs_viz.frames import open_pipeline

    return open_pipeline(None)


def via_predict(root, photo, calib_args, tag):
    out = root / f"predict-{tag}"
    r = runner.invoke(app, ["predict", str(photo), "--out", str(out), *calib_args])
    assert r.exit_code == 0, r.output
    intrinsics = json.loads((out / "photo_intrinsics.json").read_text())
    return load_npy(out / "photo_disparity.npy"), load_npy(out / "photo_depth.npy"), intrinsics, r.output


def via_view_frame(pipeline, photo, calib):
    from svs_viz.frames import SVS, CameraSpec, FrameSource, compute_methods, load_frame

    frame = load_frame(FrameSource(photo), CameraSpec(calib=calib))
    res = compute_methods(pipeline, frame, with_stereo=False)
    return res.disparities[SVS], res.prediction.depth_m, frame.camera_resolution


def via_log(root, photo, calib_args, tag):
    from test_viz_rerun import read_rrd

    rrd = root / f"log-{tag}.rrd"
    r = runner.invoke(app, ["log", str(photo), "--rrd", str(rrd), *calib_args])
    assert r.exit_code == 0, r.output
    ents = read_rrd(rrd)
    depth_row = ents["/depth"][0]
    fmt = depth_row["DepthImage:format"][0]
    depth = np.frombuffer(bytes(depth_row["DepthImage:buffer"][0]), np.float32).reshape(fmt["height"], fmt["width"])
    source = ents["/world/camera/source"][0]["TextDocument:text"][0]
    return depth, source


def via_export(root, photo, calib_args, tag):
    import open3d as o3d

    out = root / f"export-{tag}.ply"
    r = runner.invoke(app, ["export", str(photo), "--out", str(out), "--voxel", "0", "--edge-threshold", "0",
                            *calib_args])
    assert r.exit_code == 0, r.output
    points = np.asarray(o3d.io.read_point_cloud(str(out)).points)
    return points, json.loads(out.with_name("export-" + tag + ".intrinsics.json").read_text()), r.output


def via_upload(pipeline, root, photo, calib):
    """The explorer's upload: its reader (decode_upload) and its camera (the resolver, with a
    calibration upload through state.calibration_camera)."""
    from svs_viz.explorer.state import calibration_camera
    from svs_viz.explorer.uploads import decode_upload

    content = photo.read_bytes()
    image = decode_upload(photo.name, content, root)
    h, w = image.shape[:2]
    if calib is None:
        camera = resolve_camera(w, h, exif_focal_35mm=exif_focal_35mm(content))
    else:
        camera = ResolvedCamera(calibration_camera(calib.name, calib.read_bytes(), root, w, h), "calibration",
                                calib.name)
    pred = pipeline.predict(image, camera=camera)
    return pred.disparity_px, pred.depth_m, camera


@pytest.mark.parametrize("calibrated", [False, True], ids=["uncalibrated", "calibration file"])
def test_every_command_gives_one_depth_for_one_photo(photo, pipeline, calibrated):
    root, path, calib_file = photo
    calib = calib_file if calibrated else None
    args = ["--calib", str(calib_file)] if calibrated else []
    tag = "calib" if calibrated else "plain"
    expected = (resolve_camera(W, H, calib=calib_file).camera if calibrated else assumed_camera(W, H))
    source = "calibration" if calibrated else "assumed"

    disp, depth, intrinsics, output = via_predict(root, path, args, tag)
    assert intrinsics["source"] == source and f"camera {source}" in output
    assert intrinsics["fx"] == pytest.approx(expected.fx) and intrinsics["cy"] == pytest.approx(expected.cy)
    assert disp.shape == (H, W) and float(disp.max()) > 1.0

    v_disp, v_depth, v_cam = via_view_frame(pipeline, path, calib)
    assert v_cam.source == source and v_cam.camera == expected
    np.testing.assert_array_equal(v_disp, disp)
    np.testing.assert_array_equal(v_depth, depth)

    u_disp, u_depth, u_cam = via_upload(pipeline, root, path, calib)
    assert u_cam.camera == expected
    np.testing.assert_array_equal(u_disp, disp)
    np.testing.assert_array_equal(u_depth, depth)

    l_depth, l_source = via_log(root, path, args, tag)
    capped = np.where(depth <= 80.0, depth, 0).astype(np.float32)  # the log's depth cap
    np.testing.assert_array_equal(l_depth, capped)
    assert l_source.startswith(f"camera: {source}")

    points, e_intrinsics, e_output = via_export(root, path, args, tag)
    assert e_intrinsics == intrinsics and f"camera: {source}" in e_output
    kept = np.isfinite(depth) & (depth > 0) & (depth <= 80.0)
    z = np.sort(points[:, 2])
    np.testing.assert_allclose(z, np.sort(depth[kept].astype(np.float64)), rtol=1e-6)


def test_the_assumed_camera_is_not_kittis_stretched_one():
    """The defect: view / log / export stretched KITTI's camera (fy 1478 px at 1024x768)."""
    from svs_viz.frames import CameraSpec, resolve_frame_camera

    cam = resolve_frame_camera(CameraSpec(), W, H, notice=None).camera
    assert cam.fx == cam.fy == pytest.approx(721.5377 * W / 1242)
