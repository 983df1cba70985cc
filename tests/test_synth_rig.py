"""SVS-Synth rigs: KITTI's stays bit-identical, drawn rigs are reproducible and plausible,
and every ground truth (depth, disparity, occlusion, LiDAR, road plane) follows the rig."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from svs_model.errors import SVSError
from svs_model.synth.rig import (
    BASELINE_M_RANGE,
    CX_OFFSET_FRAC,
    CY_OFFSET_FRAC,
    HEIGHT_M_RANGE,
    HFOV_DEG_RANGE,
    HORIZON_ROW_FRAC,
    PITCH_DEG_MAX,
    Rig,
    kitti_rig,
    sample_rig,
)
from svs_model.synth.scene import SynthOptions, render_scene
from svs_model.synth.write import kitti_calibration, write_dataset

W, H = 320, 96
EXACT = SynthOptions.exact()
VARIED = SynthOptions.exact(rig="varied")
GT_FIELDS = ("left", "right", "disparity_left", "disparity_right", "depth_left", "depth_right",
             "occluded_left", "obj_map", "lidar_points", "tr_velo_to_cam")


def _fingerprint(scene, fields=GT_FIELDS) -> dict:
    """Per array: (dtype, shape, finite count, mean and std of the finite values); and the
    camera. Unlike a hash of the bytes these survive another numpy / OpenCV / CPU's float
    rounding (compared within a tolerance), yet a change to the geometry moves them."""
    out = {}
    for f in fields:
        a = np.asarray(getattr(scene, f))
        v = a.astype(np.float64)
        fv = v[np.isfinite(v)]
        out[f] = (str(a.dtype), a.shape, int(fv.size), float(fv.mean()) if fv.size else 0.0,
                  float(fv.std()) if fv.size else 0.0)
    out["camera"] = dict(sorted(scene.camera.to_dict().items()))
    return out


def _fingerprint_mismatches(got: dict, want: dict) -> list[str]:
    """What differs beyond float rounding: a few pixels may flip at an edge (counts within
    0.1 % + 2), means and standard deviations within 2e-3 of the spread, the camera within 1e-9."""
    bad = []
    for f, (dtype, shape, n, mean, std) in ((k, v) for k, v in want.items() if k != "camera"):
        g_dtype, g_shape, g_n, g_mean, g_std = got[f]
        rows_ok = g_shape[1:] == tuple(shape[1:]) and abs(g_shape[0] - shape[0]) <= 2 + 1e-3 * shape[0]
        if g_dtype != dtype or not (g_shape == tuple(shape) or (f == "lidar_points" and rows_ok)):
            bad.append(f"{f}: {g_dtype} {g_shape}, expected {dtype} {tuple(shape)}")
        elif abs(g_n - n) > 2 + 1e-3 * n:
            bad.append(f"{f}: {g_n} finite values, expected {n}")
        elif abs(g_mean - mean) > 2e-3 * (std + 1e-6) or abs(g_std - std) > 2e-3 * (std + 1e-6):
            bad.append(f"{f}: mean {g_mean:.6g} std {g_std:.6g}, expected {mean:.6g} {std:.6g}")
    for k, v in want["camera"].items():
        if got["camera"][k] != pytest.approx(v, rel=1e-9):
            bad.append(f"camera {k}: {got['camera'][k]}, expected {v}")
    return bad


# ``_fingerprint`` of the three renders below made with the code before rigs existed (commit
# bac371d; numpy 2.4.6, x86-64): ``mkdir -p /tmp/orig && git archive bac371d svs_model | tar
# -x -C /tmp/orig``, then run ``_fingerprint(render_scene(*args))`` with /tmp/orig first on
# PYTHONPATH. They match the current code within float rounding on any numpy / CPU.
BEFORE_RIGS = [
    ((0, 160, 48, "driving", SynthOptions()), {
        "left": ("uint8", (48, 160, 3), 23040, 80.99318576388889, 45.99568873694176),
        "right": ("uint8", (48, 160, 3), 23040, 82.99418402777778, 49.38231627433966),
        "disparity_left": ("float32", (48, 160), 7680, 4.560342092164016, 3.011399211734652),
        "disparity_right": ("float32", (48, 160), 7680, 4.523747191651879, 3.0251712402612356),
        "depth_left": ("float32", (48, 160), 7339, 17.912613010419488, 24.963468197600466),
        "depth_right": ("float32", (48, 160), 7333, 17.929384692603172, 23.740151870948083),
        "occluded_left": ("bool", (48, 160), 7680, 0.09856770833333334, 0.29808071928128504),
        "obj_map": ("uint8", (48, 160), 7680, 0.68203125, 1.7129075059743997),
        "lidar_points": ("float32", (70585, 4), 282340, 2.5481984882761894, 8.836906074420746),
        "tr_velo_to_cam": ("float64", (4, 4), 16, -0.023291156546764058, 0.5043944607415055),
        "camera": {"baseline_m": 0.5327254, "cx": 78.09057004830917, "cy": 21.689312, "fx": 92.95171658615136, "fy": 92.3568256, "height": 48, "width": 160},
    }),
    ((5, 160, 48, "flying", SynthOptions()), {
        "left": ("uint8", (48, 160, 3), 23040, 59.366710069444444, 22.29094689903333),
        "right": ("uint8", (48, 160, 3), 23040, 61.024652777777774, 22.87676260401694),
        "disparity_left": ("float32", (48, 160), 7680, 5.54502728463461, 4.292108377091719),
        "disparity_right": ("float32", (48, 160), 7680, 5.624464642256498, 4.301831388735383),
        "depth_left": ("float32", (48, 160), 7680, 13.748651634342968, 6.432961484365587),
        "depth_right": ("float32", (48, 160), 7680, 13.679323970184972, 6.594235776406374),
        "occluded_left": ("bool", (48, 160), 7680, 0.11106770833333333, 0.31421596474226915),
        "obj_map": ("uint8", (48, 160), 7680, 1.374609375, 2.4087311025715263),
        "lidar_points": ("float32", (71168, 4), 284672, 2.883767408466261, 9.432631807031619),
        "tr_velo_to_cam": ("float64", (4, 4), 16, -0.023291156546764058, 0.5043944607415055),
        "camera": {"baseline_m": 0.5327254, "cx": 79.5, "cy": 23.5, "fx": 92.95171658615136, "fy": 92.95171658615136, "height": 48, "width": 160},
    }),
    ((3, 200, 60, "driving", SynthOptions.exact()), {
        "left": ("uint8", (60, 200, 3), 36000, 71.20122222222223, 37.578028578406105),
        "right": ("uint8", (60, 200, 3), 36000, 69.37758333333333, 36.657821853577325),
        "disparity_left": ("float32", (60, 200), 12000, 6.341904594545563, 3.36295837818594),
        "disparity_right": ("float32", (60, 200), 12000, 6.016546445647876, 3.0163075319335295),
        "depth_left": ("float32", (60, 200), 12000, 17.138619940042496, 22.249031182438763),
        "depth_right": ("float32", (60, 200), 12000, 17.600254020412763, 22.60588876367831),
        "occluded_left": ("bool", (60, 200), 12000, 0.084, 0.2773878151613729),
        "obj_map": ("uint8", (60, 200), 12000, 0.014916666666666667, 0.19797514925419862),
        "lidar_points": ("float32", (70788, 4), 283152, 2.1317832851916534, 7.656869729664903),
        "tr_velo_to_cam": ("float64", (4, 4), 16, -0.023291156546764058, 0.5043944607415055),
        "camera": {"baseline_m": 0.5327254, "cx": 97.73821256038647, "cy": 27.23664, "fx": 116.1896457326892, "fy": 115.446032, "height": 60, "width": 200},
    }),
]


@pytest.mark.parametrize("args,expected", BEFORE_RIGS, ids=["driving", "flying", "driving-exact"])
def test_kitti_rig_renders_match_the_renders_before_rigs(args, expected):
    scene = render_scene(*args)
    assert _fingerprint_mismatches(_fingerprint(scene), expected) == []
    assert scene.meta["rig_source"] == "kitti"


def test_the_render_fingerprint_tells_a_changed_rig_apart():
    """The tolerance is float rounding, not geometry: the same seed through a rig 1 cm higher,
    or a principal point half a pixel off, no longer matches."""
    seed, w, h, mode, opts = BEFORE_RIGS[0][0]
    want = BEFORE_RIGS[0][1]
    base = kitti_rig(w, h)
    for changed in (dataclasses.replace(base, height_m=base.height_m + 0.01),
                    dataclasses.replace(base, cy_px=base.cy_px + 0.5)):
        scene = render_scene(seed, w, h, mode, dataclasses.replace(opts, rig=changed))
        assert _fingerprint_mismatches(_fingerprint(scene), want) != []


def test_explicit_kitti_rig_is_the_default_rig():
    default = render_scene(4, W, H, "driving", EXACT)
    explicit = render_scene(4, W, H, "driving", dataclasses.replace(EXACT, rig=kitti_rig(W, H)))
    for f in GT_FIELDS:
        np.testing.assert_array_equal(getattr(explicit, f), getattr(default, f), err_msg=f)
    assert explicit.camera == default.camera and explicit.rig == default.rig
    assert default.rig.height_m == 1.65 and default.rig.pitch_rad == 0.0
    assert explicit.meta["rig_source"] == "explicit" and default.meta["rig"] == explicit.meta["rig"]


def test_sample_rig_stays_in_its_ranges_and_spans_them():
    rng = np.random.default_rng(0)
    rigs = [sample_rig(rng, W, H) for _ in range(400)]
    hfov = np.array([r.hfov_deg(W) for r in rigs])
    base = np.array([r.baseline_m for r in rigs])
    height = np.array([r.height_m for r in rigs])
    pitch = np.degrees([r.pitch_rad for r in rigs])
    cx = np.array([r.cx_px - (W - 1) / 2 for r in rigs]) / W
    cy = np.array([r.cy_px - (H - 1) / 2 for r in rigs]) / H
    horizon = np.array([r.horizon_row() for r in rigs]) / H
    for values, (lo, hi) in ((hfov, HFOV_DEG_RANGE), (base, BASELINE_M_RANGE), (height, HEIGHT_M_RANGE),
                             (pitch, (-PITCH_DEG_MAX, PITCH_DEG_MAX)), (cx, (-CX_OFFSET_FRAC, CX_OFFSET_FRAC)),
                             (cy, (-CY_OFFSET_FRAC, CY_OFFSET_FRAC)), (horizon, HORIZON_ROW_FRAC)):
        span = hi - lo
        assert values.min() >= lo - 0.02 * span and values.max() <= hi + 0.02 * span
        assert values.min() < lo + 0.2 * span and values.max() > hi - 0.2 * span, "covers its range"
    assert (base < 0.13).mean() > 0.05, "small baselines (a 0.12 m ZED) are common"
    assert all(r.fy == r.fx_px for r in rigs)


def test_varied_rigs_differ_per_seed_and_are_reproducible():
    a, b, c = (render_scene(s, W, H, "driving", VARIED) for s in (11, 11, 12))
    for f in GT_FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.rig == b.rig and a.rig != c.rig
    assert a.meta["rig_source"] == "varied" and Rig.from_dict(a.meta["rig"]) == a.rig
    assert a.camera == a.rig.camera(W, H)
    rigs = {render_scene(s, 64, 32, "driving", SynthOptions.exact(lidar=False, rig="varied")).rig
            for s in range(6)}
    assert len(rigs) == 6 and len({r.fx_px for r in rigs}) == 6 and len({r.baseline_m for r in rigs}) == 6


def _road_fraction(scene, rows: slice, pitch_rad: float | None = None) -> np.ndarray:
    """Per pixel of ``rows``: is its 3D point on the road plane, height_m below the camera
    along gravity (in camera coordinates, accounting for ``pitch_rad``, default the rig's)?"""
    rig, cam = scene.rig, scene.camera
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    z = np.where(np.isfinite(scene.depth_left), scene.depth_left, np.nan).astype(np.float64)  # sky: NaN
    p = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=-1)[rows]
    pr = rig.pitch_rad if pitch_rad is None else pitch_rad
    down = np.array([0.0, np.cos(pr), np.sin(pr)])
    return np.abs(p @ down - rig.height_m) < 2e-3 * rig.height_m


PITCHED = [Rig(260.0, 150.3, 52.7, 0.12, 1.3, np.radians(4.0)),  # wide, ZED-like baseline, looking down
           Rig(430.0, 170.0, 30.0, 0.75, 2.1, np.radians(-3.0))]  # narrow, wide baseline, high, looking up


@pytest.fixture(scope="module")
def pitched_scenes() -> list:
    scenes = [render_scene(seed, W, H, "driving", dataclasses.replace(EXACT, rig=rig))
              for seed, rig in zip((0, 4), PITCHED, strict=True)]
    scenes += [render_scene(seed, W, H, "driving", VARIED) for seed in (2, 3)]
    return scenes


def test_disparity_is_fx_baseline_over_depth_for_the_rig(pitched_scenes):
    for s in pitched_scenes:
        assert s.camera.fx == s.rig.fx_px and s.camera.baseline_m == s.rig.baseline_m
        fb = s.rig.fx_px * s.rig.baseline_m
        for disp, depth in ((s.disparity_left, s.depth_left), (s.disparity_right, s.depth_right)):
            finite = np.isfinite(depth)
            assert finite.mean() > 0.5
            np.testing.assert_allclose(disp[finite] * depth[finite], fb, rtol=1e-5)
            assert (disp[~finite] == 0).all()


def test_road_plane_lies_height_below_the_pitched_camera(pitched_scenes):
    for s in pitched_scenes:
        bottom = _road_fraction(s, slice(H - 4, H))
        assert bottom.mean() > 0.3, "the bottom rows show road, height_m below along gravity"
        if abs(s.rig.pitch_rad) > np.radians(1):
            assert _road_fraction(s, slice(H - 4, H), pitch_rad=0.0).mean() < 0.1, "pitch matters"
            assert _road_fraction(s, slice(H - 4, H), pitch_rad=-s.rig.pitch_rad).mean() < 0.1
        rows = np.nonzero(_road_fraction(s, slice(0, H)).any(axis=1))[0]
        assert rows.min() > s.rig.horizon_row(), "the road lies below the horizon"
        assert rows.min() < s.rig.horizon_row() + 0.15 * H, "and reaches up to it"


def _grid() -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    return u, v


def test_a_point_seen_in_both_views_lands_where_the_disparity_says(pitched_scenes):
    u, v = _grid()
    for s in pitched_scenes:
        vis = np.isfinite(s.depth_left) & ~s.occluded_left
        assert vis.mean() > 0.4
        d_r = cv2.remap(s.disparity_right, u - s.disparity_left, v, cv2.INTER_LINEAR)
        assert (np.abs(d_r - s.disparity_left)[vis] < 0.05).mean() > 0.95
        z_r = cv2.remap(np.where(np.isfinite(s.depth_right), s.depth_right, 0).astype(np.float32),
                        u - s.disparity_left, v, cv2.INTER_NEAREST)
        assert (np.abs(z_r - s.depth_left)[vis] < 0.02 * s.depth_left[vis]).mean() > 0.9
        warped = cv2.remap(s.right.astype(np.float32), u - s.disparity_left, v, cv2.INTER_LINEAR)
        err = np.abs(warped - s.left.astype(np.float32)).mean(axis=2)
        off = cv2.remap(s.right.astype(np.float32), u - s.disparity_left - 1.0, v, cv2.INTER_LINEAR)
        err_off = np.abs(off - s.left.astype(np.float32)).mean(axis=2)
        assert np.median(err[vis]) < 1.0 and err[vis].mean() < 0.5 * err_off[vis].mean()
        out_of_view = np.isfinite(s.depth_left) & (u - s.disparity_left < 0)
        assert s.occluded_left[out_of_view].all()


def test_lidar_follows_the_rig(pitched_scenes):
    for s in pitched_scenes:
        calib = kitti_calibration(s.camera, s.tr_velo_to_cam)
        rect = np.eye(4)
        rect[:3, :3] = calib["R_rect_00"]
        proj = calib["P_rect_02"] @ rect @ calib["Tr_velo_to_cam"]
        pts = s.lidar_points.astype(np.float64)
        uvz = np.hstack([pts[:, :3], np.ones((len(pts), 1))]) @ proj.T
        z = uvz[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            pu, pv = uvz[:, 0] / z, uvz[:, 1] / z
        inside = (pu >= 0) & (pu <= W - 1) & (pv >= 0) & (pv <= H - 1) & (z > 0)
        assert inside.sum() > 1000
        d_map = map_coordinates(s.disparity_left, [pv[inside], pu[inside]], order=1)
        err = np.abs(d_map - s.camera.focal_baseline / z[inside])
        assert np.median(err) < 1e-3 and (err < 0.05).mean() > 0.8
        # the LiDAR is level on the car, 8 cm above the camera: the road is height + 0.08 below
        ground = pts[(pts[:, 2] < -1.0) & (np.hypot(pts[:, 0], pts[:, 1]) < 15)]
        assert np.median(ground[:, 2]) == pytest.approx(-(s.rig.height_m + 0.08), abs=0.05)
        # its sector covers the image's sides, however wide the rig
        cols = np.round(pu[inside]).astype(int)
        assert cols.min() < 0.02 * W and cols.max() > 0.98 * W


def test_one_world_through_two_focal_lengths_has_the_same_depth():
    """fx and 1.5 fx about the same integer principal point: pixel (c + 2k) of the first
    image and (c + 3k) of the second look along the same ray."""
    narrow = Rig(200.0, 160.0, 48.0, 0.5, 1.65, np.radians(2.0))
    wide_f = dataclasses.replace(narrow, fx_px=300.0)
    a, b = (render_scene(21, W, H, "driving", dataclasses.replace(EXACT, rig=r)) for r in (narrow, wide_f))
    np.testing.assert_array_equal(a.lidar_points, b.lidar_points)  # the same world
    k_u, k_v = np.arange(-53, 53), np.arange(-16, 16)
    za = a.depth_left[np.ix_(48 + 2 * k_v, 160 + 2 * k_u)]
    zb = b.depth_left[np.ix_(48 + 3 * k_v, 160 + 3 * k_u)]
    both = np.isfinite(za) & np.isfinite(zb)
    assert both.mean() > 0.6 and (np.isfinite(za) == np.isfinite(zb)).mean() > 0.99
    rel = np.abs(za[both] - zb[both]) / za[both]
    assert np.median(rel) < 1e-5 and (rel < 1e-3).mean() > 0.98
    da = a.disparity_left[np.ix_(48 + 2 * k_v, 160 + 2 * k_u)]
    db = b.disparity_left[np.ix_(48 + 3 * k_v, 160 + 3 * k_u)]
    assert np.median(db[both] / da[both]) == pytest.approx(1.5, rel=1e-4)


def test_every_varied_rig_sees_road_sky_and_objects():
    opts = SynthOptions.exact(lidar=False, rig="varied")
    with_cars = 0
    for seed in range(12):
        s = render_scene(seed, 160, 48, "driving", opts)
        assert _road_fraction(s, slice(40, 48)).mean() > 0.3, f"seed {seed}: road at the bottom"
        assert (~np.isfinite(s.depth_left[:8]) | (s.depth_left[:8] > 8)).mean() > 0.4, f"seed {seed}: open top"
        with_cars += bool((s.obj_map > 0).sum() > 10)
    assert with_cars >= 9


def test_flying_mode_takes_the_rig_intrinsics_but_no_pitch():
    opts = SynthOptions.exact(lidar=False, rig="varied")
    s = render_scene(5, W, H, "flying", opts)
    drawn = sample_rig(np.random.default_rng([5, 2]), W, H)
    assert s.rig == dataclasses.replace(drawn, pitch_rad=0.0) and s.camera == s.rig.camera(W, H)
    finite = np.isfinite(s.depth_left)
    np.testing.assert_allclose(s.disparity_left[finite] * s.depth_left[finite], s.camera.focal_baseline, rtol=1e-5)
    assert 0.04 * W < s.disparity_left.max() < 0.12 * W, "disparities spread as with the KITTI focal"


def test_bad_rigs_raise_svserror(tmp_path):
    with pytest.raises(SVSError, match="rig"):
        render_scene(0, W, H, "driving", SynthOptions(rig="fisheye"))
    for bad in (dict(fx_px=-5.0), dict(baseline_m=0.0), dict(height_m=float("nan")), dict(pitch_rad=1.2)):
        with pytest.raises(SVSError, match="rig"):
            render_scene(0, W, H, "driving", SynthOptions(rig=dataclasses.replace(PITCHED[0], **bad)))
    for layout in ("kitti-raw", "sceneflow"):
        with pytest.raises(SVSError, match="kitti2015"):
            write_dataset(tmp_path / layout, 1, 0, (64, 32), layout=layout,
                          options=SynthOptions(rig="varied"), progress=False)
        assert not any((tmp_path / layout).rglob("*.png"))


def test_kitti2015_layout_writes_each_scenes_own_rig(tmp_path):
    from svs_model.data import kitti_stereo
    from svs_model.synth.write import scene_seed

    opts = SynthOptions(rig="varied", lidar=False)
    write_dataset(tmp_path, 3, 7, (160, 48), layout="kitti2015", options=opts, progress=False)
    ds = kitti_stereo.KittiStereoDataset(tmp_path)
    fbs = set()
    for i in range(3):
        scene = render_scene(scene_seed(7, i), 160, 48, "driving", opts)
        sample = ds[i]
        np.testing.assert_array_equal(sample.left, scene.left)
        assert sample.camera.fx == pytest.approx(scene.camera.fx, rel=1e-5)
        assert sample.camera.focal_baseline == pytest.approx(scene.camera.focal_baseline, rel=1e-5)
        fbs.add(round(sample.camera.focal_baseline, 3))
    assert len(fbs) == 3
