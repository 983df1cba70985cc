"""File formats shared by every reader and writer: images, PFM, KITTI 16-bit disparity,
atomic writes. Every failure is an ``SVSError`` naming the file."""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from svs_model.errors import SVSError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp", ".tif", ".tiff", ".webp")
# A 20000x20000 PNG is a few hundred KB on disk and >10 GB once decoded and resized: images
# above this many pixels are refused from their header, before decoding.
MAX_PIXELS_ENV = "SVS_MAX_IMAGE_PIXELS"
DEFAULT_MAX_PIXELS = 50_000_000


class WriteError(SVSError):
    """A file could not be written: ``path`` (the target) and ``reason`` (in words)."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        super().__init__(f"{path}: cannot write ({reason})")
        self.path, self.reason = Path(path), reason


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path beside ``path``; rename it onto ``path`` only if the block succeeds.

    The temp name keeps the suffix so writers that dispatch on it (cv2, open3d, numpy) work.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SVSError(f"{path.parent}: cannot create output folder ({e.strerror})") from None
    if not os.access(path.parent, os.W_OK):
        raise SVSError(f"{path.parent}: output folder is not writable")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    except OSError as e:  # e.g. /proc: "writable" to access(), yet no file can be made there
        raise SVSError(f"{path.parent}: cannot write a file there ({e.strerror})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    apply_default_mode(tmp_path)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except OSError as e:  # a full disk, a quota, an I/O error: one line naming the target
        raise WriteError(path, write_error_reason(e, path.parent)) from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def captured_native_stderr() -> Iterator[list[str]]:
    """Redirect file descriptor 2 to a temp file within the block, so C/C++ libraries that
    print to stderr themselves (open3d's RPly, OpenVINO's frontends) do not put lines before
    our one ``error:`` line. Yields a list that holds the captured lines once the block
    ends (the caller may quote them). Python's own ``sys.stderr`` is flushed first."""
    import sys

    lines: list[str] = []
    try:
        sink = tempfile.TemporaryFile()  # noqa: SIM115 - closed by the with below
    except OSError:  # no temp space: drop the library's lines rather than fail
        sink = open(os.devnull, "w+b")  # noqa: SIM115 - closed below
    with sink:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            try:
                sink.seek(0)
                lines.extend(sink.read().decode(errors="replace").splitlines())
            except OSError:
                pass


def write_error_reason(e: OSError, folder: str | os.PathLike) -> str:
    """Why a write into ``folder`` failed, in words: the errno's text, or, for writers that
    raise OSError without an errno (numpy's ``tofile``: "N requested and M written"), "no
    space left on device" when the disk under ``folder`` is full."""
    if e.strerror:
        return e.strerror[0].lower() + e.strerror[1:]
    try:
        import shutil

        if shutil.disk_usage(folder).free < 1 << 16:
            return "no space left on device"
    except OSError:
        pass
    return str(e) or type(e).__name__


def check_path_length(path: str | os.PathLike, option: str, extra_bytes: int = 0) -> None:
    """SVSError when ``path`` (made absolute, plus ``extra_bytes`` for the names that will be
    made inside or beside it) is longer than the system allows (PATH_MAX), or one of its
    components longer than NAME_MAX: the OS would refuse with "file name too long" only
    after minutes of model work."""
    full = os.fsencode(os.path.abspath(path))
    try:
        path_max = os.pathconf("/", "PC_PATH_MAX")
        name_max = os.pathconf("/", "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):  # no pathconf (Windows): Linux's limits
        path_max, name_max = 4096, 255
    total = len(full) + extra_bytes
    if total >= path_max:
        raise SVSError(f"{option}: the path is {len(full)} bytes long, too long for this system "
                       f"(PATH_MAX {path_max} bytes, with the names of the files written there); "
                       "pick a shorter one")
    for part in full.split(b"/"):
        if len(part) > name_max:
            raise SVSError(f"{option}: a name in the path is {len(part)} bytes long, over this "
                           f"system's limit of {name_max} (NAME_MAX): {os.fsdecode(part[:40])}...")


def apply_default_mode(path: str | os.PathLike) -> None:
    """Give ``path`` (and, for a folder, everything in it) the umask-based mode a plain
    open()/mkdir() would: mkstemp/mkdtemp and some writers create 0600/0700 entries."""
    umask = os.umask(0)
    os.umask(umask)
    path = Path(path)
    entries = [path, *path.rglob("*")] if path.is_dir() else [path]
    for p in entries:
        os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~umask)


def require_file(path: str | os.PathLike, what: str = "file") -> Path:
    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: {what} not found")
    return path


def max_image_pixels() -> int:
    """The pixel limit of ``read_image_rgb``: $SVS_MAX_IMAGE_PIXELS, default 50 MP."""
    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(float(text))
    except (ValueError, OverflowError):
        raise SVSError(f"${MAX_PIXELS_ENV}: expected a number of pixels, got {text!r}") from None
    if value < 1:
        raise SVSError(f"${MAX_PIXELS_ENV}: expected a positive number of pixels, got {text!r}")
    return value


def image_header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file's header without decoding the pixels (PIL's lazy
    open); None when PIL is missing or does not know the format (cv2 may still)."""
    try:
        from PIL import Image
    except ImportError:
        return None
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PIL's own DecompressionBombWarning
        limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
        try:
            with Image.open(path) as im:
                return int(im.size[0]), int(im.size[1])
        except Exception:  # noqa: BLE001 - any header PIL cannot parse: leave it to cv2
            return None
        finally:
            Image.MAX_IMAGE_PIXELS = limit


def check_image_pixels(path: Path) -> None:
    """SVSError when the header of ``path`` declares more than ``max_image_pixels()``."""
    size = image_header_size(path)
    limit = max_image_pixels()
    if size is not None and size[0] * size[1] > limit:
        raise SVSError(f"{path}: image is {size[0]}x{size[1]} ({size[0] * size[1] / 1e6:.0f} MP), "
                       f"above the {limit / 1e6:g} MP limit (raise it with ${MAX_PIXELS_ENV})")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def check_png_bytes(path: Path, data: bytes, what: str = "image") -> None:
    """SVSError for a PNG that libpng would reject with a ``libpng error: ...`` line on
    stderr (printed by libpng itself, before OpenCV returns): truncated (no IEND chunk at
    the end) or with a damaged chunk (a CRC mismatch, found by PIL's verify, which reads
    the chunks without decoding the pixels). Not a PNG: nothing to check."""
    if data[:8] != PNG_SIGNATURE:
        return
    if PNG_IEND not in data[-4096:]:
        raise SVSError(f"{path}: cannot decode {what} (truncated PNG: no IEND chunk at the end)")
    try:
        import io

        from PIL import Image
    except ImportError:
        return
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PIL's own DecompressionBombWarning: ours was checked
        limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
        try:
            with Image.open(io.BytesIO(data)) as im:
                im.verify()
        except Exception as e:  # noqa: BLE001 - PIL raises SyntaxError, OSError, ... for a bad chunk
            raise SVSError(f"{path}: cannot decode {what} (damaged PNG: "
                           f"{str(e).strip() or type(e).__name__})") from None
        finally:
            Image.MAX_IMAGE_PIXELS = limit


def check_image_file(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image file from its header and its last bytes, without decoding
    the pixels: SVSError for a header no reader knows, a size above ``max_image_pixels()``,
    or a PNG / JPEG cut short (no IEND chunk / end-of-image marker). A cheap check of every
    file of a data set before the first step, so a broken file is not found hours later."""
    path = require_file(path, "image")
    size = image_header_size(path)
    if size is None:
        raise SVSError(f"{path}: cannot decode the image header (not an image, or damaged)")
    check_image_pixels(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            f.seek(max(0, path.stat().st_size - 4096))
            tail = f.read()
    except OSError as e:
        raise SVSError(f"{path}: cannot read image ({e.strerror})") from None
    if head == PNG_SIGNATURE and PNG_IEND not in tail:
        raise SVSError(f"{path}: cannot decode image (truncated PNG: no IEND chunk at the end)")
    if head[:2] == b"\xff\xd8" and b"\xff\xd9" not in tail[-1024:]:
        raise SVSError(f"{path}: truncated JPEG (no end-of-image marker)")
    return size


def exif_orientation(data: bytes) -> int:
    """The EXIF Orientation tag (1..8) of an encoded image; 1 (upright) when absent or unreadable."""
    try:
        import io

        from PIL import Image
    except ImportError:
        return 1
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
        try:
            with Image.open(io.BytesIO(data)) as im:
                value = int(im.getexif().get(0x0112, 1))
        except Exception:  # noqa: BLE001 - a header PIL cannot parse has no orientation to apply
            return 1
        finally:
            Image.MAX_IMAGE_PIXELS = limit
    return value if 1 <= value <= 8 else 1


def apply_exif_orientation(image: np.ndarray, orientation: int) -> np.ndarray:
    """(H, W, C) as stored -> as meant to be seen, for EXIF Orientation 1..8 (what Pillow's
    ``ImageOps.exif_transpose`` does, on the array cv2 decoded)."""
    transforms = {
        2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
        5: lambda a: a.swapaxes(0, 1), 6: lambda a: np.rot90(a, -1), 7: lambda a: np.rot90(a, 2).swapaxes(0, 1),
        8: lambda a: np.rot90(a, 1),
    }
    t = transforms.get(orientation)
    return image if t is None else np.ascontiguousarray(t(image))


def read_image_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read an 8- or 16-bit colour image as (H, W, 3) uint8 RGB (greyscale is replicated;
    16-bit keeps its top 8 bits), turned upright by its EXIF orientation (a phone's portrait
    JPEG is stored sideways). Refused: images above ``max_image_pixels()`` (checked from
    the header, before decoding) and float images (e.g. float TIFF: no agreed value range)."""
    path = require_file(path, "image")
    check_image_pixels(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SVSError(f"{path}: cannot read image ({e.strerror})") from None
    # libjpeg decodes a truncated JPEG with only a warning (grey bottom rows): check the
    # end-of-image marker ourselves.
    if data[:2] == b"\xff\xd8" and b"\xff\xd9" not in data[-1024:]:
        raise SVSError(f"{path}: truncated JPEG (no end-of-image marker)")
    check_png_bytes(path, data)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None or img.size == 0:
        raise SVSError(f"{path}: cannot decode image (unreadable or truncated)")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise SVSError(f"{path}: {img.dtype} pixels; expected an 8- or 16-bit image (convert float "
                       "images to 8-bit: their value range is not defined)")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    return apply_exif_orientation(np.ascontiguousarray(img[:, :, ::-1]), exif_orientation(data))


def write_image_rgb(path: str | os.PathLike, image_rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB atomically (format from the suffix)."""
    _write_encoded(path, np.ascontiguousarray(image_rgb[:, :, ::-1]), "image")


def _write_encoded(path: str | os.PathLike, image: np.ndarray, what: str) -> None:
    """Encode ``image`` (OpenCV channel order) in memory by the suffix of ``path``, then
    write the bytes atomically: a full disk is then an OSError with its reason (which
    ``atomic_path`` turns into one line), where cv2.imwrite only returns False after
    printing a ``libpng error`` line of its own."""
    suffix = Path(path).suffix.lower() or ".png"
    try:
        ok, buf = cv2.imencode(suffix, image)
    except cv2.error:
        ok, buf = False, None
    if not ok:
        raise SVSError(f"{path}: cannot encode {what} as {suffix}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())


def read_kitti_disparity(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """KITTI 16-bit PNG disparity: value / 256 px, 0 = no measurement.

    Returns:
        disparity_px: (H, W) float32, 0 where invalid.
        valid: (H, W) bool.
    """
    path = require_file(path, "disparity map")
    check_image_pixels(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SVSError(f"{path}: cannot read disparity PNG ({e.strerror})") from None
    check_png_bytes(path, data, "disparity PNG")  # before libpng prints its own line about it
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if raw is None:
        raise SVSError(f"{path}: cannot decode disparity PNG (unreadable or truncated)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise SVSError(f"{path}: KITTI disparity must be a single-channel 16-bit PNG, got {raw.dtype} {raw.shape}")
    valid = raw > 0
    return (raw.astype(np.float32) / 256.0) * valid, valid


def write_kitti_disparity(path: str | os.PathLike, disparity_px: np.ndarray) -> None:
    """Write disparity as KITTI's 16-bit PNG (x 256, 0 = invalid; negative/NaN -> 0)."""
    d = np.nan_to_num(np.asarray(disparity_px, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    raw = np.clip(np.round(d * 256.0), 0, 65535).astype(np.uint16)
    _write_encoded(path, raw, "disparity PNG")


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """Read a PFM file: (H, W) or (H, W, 3) float32, top row first.

    PFM stores rows bottom-up; a negative scale means little-endian data.
    """
    path = require_file(path, "PFM file")
    with open(path, "rb") as f:
        header = f.readline().rstrip()
        if header not in (b"PF", b"Pf"):
            raise SVSError(f"{path}: malformed PFM (header must be 'PF' or 'Pf', got {header[:10]!r})")
        channels = 3 if header == b"PF" else 1
        dims = f.readline()
        while dims.startswith(b"#"):
            dims = f.readline()
        m = re.match(rb"^\s*(\d+)\s+(\d+)\s*$", dims)
        if not m:
            raise SVSError(f"{path}: malformed PFM (bad size line {dims[:20]!r})")
        width, height = int(m.group(1)), int(m.group(2))
        try:
            scale = float(f.readline().strip())
        except ValueError:
            raise SVSError(f"{path}: malformed PFM (bad scale line)") from None
        if scale == 0 or not np.isfinite(scale):
            raise SVSError(f"{path}: malformed PFM (scale is {scale}; expected a finite non-zero "
                           "number whose sign gives the byte order)")
        dtype = "<f4" if scale < 0 else ">f4"
        count = width * height * channels
        if width == 0 or height == 0:
            raise SVSError(f"{path}: malformed PFM (size {width}x{height})")
        raw = f.read()
        data = np.frombuffer(raw[: len(raw) // 4 * 4], dtype=dtype)
    if data.size < count:
        raise SVSError(f"{path}: truncated PFM ({data.size} of {count} values)")
    shape = (height, width, channels) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(data[:count].reshape(shape))).astype(np.float32)


def write_pfm(path: str | os.PathLike, array: np.ndarray, little_endian: bool = True) -> None:
    """Write (H, W) or (H, W, 3) float32 as PFM (bottom-up rows), atomically."""
    a = np.asarray(array, dtype=np.float32)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise SVSError(f"{path}: PFM holds (H, W) or (H, W, 3) arrays, got {a.shape}")
    header = b"PF\n" if a.ndim == 3 else b"Pf\n"
    data = np.flipud(a).astype("<f4" if little_endian else ">f4")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        f.write(f"{a.shape[1]} {a.shape[0]}\n".encode())
        f.write(b"-1.0\n" if little_endian else b"1.0\n")
        f.write(data.tobytes())


def save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """np.save, atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, array)


def load_npy(path: str | os.PathLike) -> np.ndarray:
    """np.load with pickles refused."""
    path = require_file(path, "array file")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise SVSError(f"{path}: cannot read .npy ({e})") from None


def check_finite(array: np.ndarray, name: str) -> None:
    """Raise SVSError if ``array`` holds NaN or inf."""
    if not np.isfinite(array).all():
        raise SVSError(f"{name}: contains NaN or inf values")


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image files of a folder in name order; other files are skipped with a warning."""
    import warnings

    folder = Path(folder)
    if not folder.is_dir():
        raise SVSError(f"{folder}: folder not found")
    images, skipped = [], []
    for p in sorted(folder.iterdir()):
        if p.is_file():
            (images if p.suffix.lower() in IMAGE_SUFFIXES else skipped).append(p)
    if skipped:
        warnings.warn(f"{folder}: skipping {len(skipped)} non-image file(s): "
                      + ", ".join(p.name for p in skipped[:5]), stacklevel=2)
    if not images:
        raise SVSError(f"{folder}: no images found")
    return images
