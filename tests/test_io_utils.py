"""io_utils: atomic writes, images, PFM (both byte orders, bottom-up rows), KITTI 16-bit
disparity, npy, and the SVSError every bad file must raise."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from svs_model.errors import SVSError
from svs_model.io_utils import (
    atomic_path,
    check_finite,
    list_images,
    load_npy,
    read_image_rgb,
    read_kitti_disparity,
    read_pfm,
    save_npy,
    write_image_rgb,
    write_kitti_disparity,
    write_pfm,
)


def test_atomic_path_failure_leaves_nothing(tmp_path):
    target = tmp_path / "out" / "result.txt"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half written")
        raise RuntimeError("writer crashed")
    assert not target.exists()
    assert list(target.parent.iterdir()) == []  # the temp file is gone too


def test_atomic_path_failure_keeps_previous_file(tmp_path):
    target = tmp_path / "result.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("new but broken")
        raise RuntimeError
    assert target.read_text() == "old"
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".txt" and tmp != target
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["result.txt"]


def test_image_round_trip_is_rgb(tmp_path, rng):
    img = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    write_image_rgb(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_image_rgb(tmp_path / "a.png"), img)
    # cv2 stores BGR: the first channel on disk is our blue
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "a.png"))[:, :, 0], img[:, :, 2])


def test_image_grey_rgba_and_16bit(tmp_path, rng):
    grey = rng.integers(0, 256, (5, 6), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    out = read_image_rgb(tmp_path / "g.png")
    assert out.shape == (5, 6, 3) and (out == grey[:, :, None]).all()
    bgra = rng.integers(0, 256, (5, 6, 4), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    np.testing.assert_array_equal(read_image_rgb(tmp_path / "a.png"), bgra[:, :, 2::-1])
    deep = (grey.astype(np.uint16) << 8) | 0x7F
    cv2.imwrite(str(tmp_path / "d.png"), deep)
    np.testing.assert_array_equal(read_image_rgb(tmp_path / "d.png")[:, :, 0], grey)


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_truncated_image_raises(tmp_path, rng, suffix):
    path = tmp_path / f"t{suffix}"
    cv2.imwrite(str(path), rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SVSError, match=r"t\.(png|jpg).*truncated"):
        read_image_rgb(path)


def test_garbage_and_missing_image_raise(tmp_path):
    (tmp_path / "x.png").write_bytes(b"not an image at all")
    with pytest.raises(SVSError, match="x.png"):
        read_image_rgb(tmp_path / "x.png")
    with pytest.raises(SVSError, match="not found"):
        read_image_rgb(tmp_path / "missing.png")


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(4, 5), (4, 5, 3)])
def test_pfm_round_trip(tmp_path, rng, little_endian, shape):
    a = rng.normal(size=shape).astype(np.float32)
    a.flat[0] = np.inf  # Middlebury's "unknown"
    path = tmp_path / "a.pfm"
    write_pfm(path, a, little_endian=little_endian)
    back = read_pfm(path)
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(back, a)
    # independent decode of the bytes: header, size, scale sign, bottom row first
    raw = path.read_bytes()
    header, size, scale, data = raw.split(b"\n", 3)
    assert header == (b"PF" if len(shape) == 3 else b"Pf")
    assert size.split() == [b"5", b"4"]
    assert (float(scale) < 0) == little_endian
    n = 5 * (3 if len(shape) == 3 else 1)
    first_stored_row = struct.unpack(("<" if little_endian else ">") + "f" * n, data[: 4 * n])
    np.testing.assert_array_equal(np.array(first_stored_row, np.float32), a[-1].ravel())


def test_pfm_big_endian_written_by_hand(tmp_path):
    path = tmp_path / "be.pfm"
    rows = np.array([[1.0, 2.0], [3.0, 4.0]], ">f4")  # stored bottom-up
    path.write_bytes(b"Pf\n2 2\n1.0\n" + rows.tobytes())
    np.testing.assert_array_equal(read_pfm(path), [[3.0, 4.0], [1.0, 2.0]])


@pytest.mark.parametrize("content, message", [
    (b"P6\n2 2\n-1\n" + b"\0" * 16, "header"),
    (b"Pf\ntwo two\n-1\n" + b"\0" * 16, "size"),
    (b"Pf\n2 2\nabc\n" + b"\0" * 16, "scale"),
    (b"Pf\n2 2\n0\n" + b"\0" * 16, "scale"),
    (b"Pf\n2 2\n-1\n" + b"\0" * 10, "truncated"),
    (b"PF\n2 2\n-1\n" + b"\0" * 16, "truncated"),  # 3 channels need 48 bytes
])
def test_malformed_pfm_raises(tmp_path, content, message):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(SVSError, match=rf"bad\.pfm.*{message}"):
        read_pfm(path)


def test_write_pfm_rejects_bad_shape(tmp_path):
    with pytest.raises(SVSError, match="PFM"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))
    assert not (tmp_path / "x.pfm").exists()


def test_kitti_disparity_round_trip(tmp_path, rng):
    disp = rng.uniform(1, 200, (6, 7)).astype(np.float32)
    disp[0, 0] = 0
    disp[1, 1] = np.nan
    disp[2, 2] = -3
    write_kitti_disparity(tmp_path / "d.png", disp)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    back, valid = read_kitti_disparity(tmp_path / "d.png")
    expect_valid = np.isfinite(disp) & (disp > 0)
    np.testing.assert_array_equal(valid, expect_valid)
    assert np.abs(back[valid] - disp[valid]).max() <= 0.5 / 256 + 1e-6
    assert (back[~valid] == 0).all()


def test_kitti_disparity_rejects_8bit(tmp_path):
    cv2.imwrite(str(tmp_path / "d8.png"), np.zeros((3, 3), np.uint8))
    with pytest.raises(SVSError, match="16-bit"):
        read_kitti_disparity(tmp_path / "d8.png")


def test_npy_round_trip_and_pickle_refused(tmp_path):
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    save_npy(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(load_npy(tmp_path / "a.npy"), a)
    np.save(tmp_path / "o.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(SVSError, match="o.npy"):
        load_npy(tmp_path / "o.npy")


def test_check_finite():
    check_finite(np.ones(3), "ok")
    with pytest.raises(SVSError, match="depth"):
        check_finite(np.array([1.0, np.nan]), "depth")


def test_list_images(tmp_path, rng):
    for name in ("b.png", "a.jpg"):
        cv2.imwrite(str(tmp_path / name), rng.integers(0, 256, (4, 4, 3), dtype=np.uint8))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.warns(UserWarning, match="notes.txt"):
        assert [p.name for p in list_images(tmp_path)] == ["a.jpg", "b.png"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(SVSError, match="no images"):
        list_images(tmp_path / "empty")
