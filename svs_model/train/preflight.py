"""Checks before the first training step, so that a run fails in its first seconds, not after
its last step: the output folder locked against a second training, a ``--resume`` whose
arguments differ from the saved run refused, training and held-out pairs disjoint, the
teacher's labels counted and their headers checked, and every stage of a recipe given the
inputs it needs (and no input it would ignore)."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from svs_model.errors import SVSError

LOCK_FILE = ".train.lock"
# Recipe fields a resumed run may change: how long it runs and how often it saves and logs.
RESUMABLE_FIELDS = ("steps", "ckpt_every", "ckpt_minutes", "num_workers", "log_every", "sample_every")
TEACHER_SAMPLE = 16  # teacher maps decoded before step 1 to catch a folder of empty maps


# ----------------------------------------------------------------------------- the output folder


@contextlib.contextmanager
def locked_out_dir(out_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``out_dir`` for the block: a second training into the same
    folder (which would replace this one's state and checkpoint) is refused at its start.
    The lock (``fcntl.flock`` on OUT/.train.lock) goes with the process, however it ends.
    Only rank 0 locks under torchrun (all ranks share OUT)."""
    if int(os.environ.get("RANK", "0")) != 0:
        yield
        return
    import fcntl

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise SVSError(f"{out_dir}: cannot create the training lock ({e.strerror})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            raise SVSError(f"--out {out_dir}: another training is writing there ({holder}); wait for it, "
                           "or give another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


# ----------------------------------------------------------------------------- resume


def _normalised(value) -> object:
    """``value`` as JSON reads it back (tuples become lists), for comparing with a saved one."""
    return json.loads(json.dumps(value, default=str))


def run_identity(recipe_dict: dict, **arguments) -> dict:
    """What a training run's result depends on: its recipe (less ``RESUMABLE_FIELDS``) and
    the arguments outside it (data folders, initial weights, preset). Saved in the training
    state; ``--resume`` refuses a run whose identity differs."""
    recipe = {k: v for k, v in recipe_dict.items() if k not in RESUMABLE_FIELDS}
    return _normalised({"recipe": recipe, **arguments})


def _flat(tree, prefix: str = "") -> dict:
    if isinstance(tree, dict):
        out: dict = {}
        for k, v in tree.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: tree}


def check_resume_identity(state_dir: Path, saved: dict | None, identity: dict | None) -> None:
    """SVSError listing what differs between the saved run (``saved``: its identity, None
    for a state written before identities were saved, which is accepted) and this one."""
    if saved is None or identity is None:
        return
    a, b = _flat(saved), _flat(_normalised(identity))
    diffs = [k for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)]
    if not diffs:
        return
    shown = "; ".join(f"{k.removeprefix('recipe.').replace('optimizer.', 'optimizer ')}: "
                      f"saved {a.get(k)!r}, now {b.get(k)!r}" for k in diffs[:3])
    more = f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else ""
    raise SVSError(f"--resume: {state_dir} was trained with other settings ({shown}{more}); resume with "
                   "the same arguments, or start in another --out")


# ----------------------------------------------------------------------------- real pairs


def _left_paths(roots: list[Path]) -> dict[Path, Path]:
    """{resolved left image: as found} of every pair under ``roots`` (no file is read)."""
    from svs_model.data.real_pairs import discover_pairs

    return {p.left.resolve(): p.left for root in roots for p in discover_pairs(root)}


def check_held_out_disjoint(roots: list[Path], val_roots: list[Path] | None) -> None:
    """``--val-root`` pairs must not be training pairs (the same folder, one inside the other,
    or links to the same files): scores on them would not be held out."""
    if not val_roots:
        return
    train = _left_paths(roots)
    shared = sorted(set(train) & set(_left_paths(list(val_roots))))
    if shared:
        raise SVSError(f"--val-root {', '.join(map(str, val_roots))}: {len(shared)} of its pairs are also "
                       f"training pairs under --root (e.g. {train[shared[0]]}); held-out pairs must be "
                       "outside the training folders")


def _png_ihdr(path: Path) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, colour type) from a PNG's IHDR, None for another format."""
    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"), head[24], head[25]


def check_teacher_file(path: Path, size_wh: tuple[int, int]) -> None:
    """A teacher map's header and end (no pixels decoded): a complete single-channel 16-bit
    PNG of the pair's image size (KITTI's disparity format)."""
    from svs_model.io_utils import check_image_file

    check_image_file(path)  # a header a reader knows, not cut short
    ihdr = _png_ihdr(path)
    if ihdr is None:
        raise SVSError(f"{path}: teacher map must be a KITTI 16-bit PNG, not another format")
    w, h, depth, colour = ihdr
    if depth != 16 or colour != 0:
        raise SVSError(f"{path}: teacher map must be a single-channel 16-bit PNG (KITTI disparity), got "
                       f"{depth}-bit colour type {colour}")
    if (w, h) != tuple(size_wh):
        raise SVSError(f"{path}: teacher map is {w}x{h}, its image {size_wh[0]}x{size_wh[1]}")


def check_teacher_labels(pairs: list, teacher: Path, what: str = "training pairs") -> int:
    """Check every teacher map of ``pairs`` (``PairPaths``) before step 1 and return how many
    pairs have one: each map's header (``check_teacher_file``), and a sample of up to
    ``TEACHER_SAMPLE`` left maps decoded, which must not all be empty. SVSError when the
    folder labels none of the pairs (the stage would silently train on SGBM proxies)."""
    from svs_model.data.teacher_labels import teacher_files
    from svs_model.io_utils import check_image_file, read_kitti_disparity

    labelled = []
    for p in pairs:
        files = teacher_files(p.left, teacher)
        if files is None:
            continue
        size = check_image_file(p.left)
        check_teacher_file(files[0], size)
        if files[1].is_file():
            check_teacher_file(files[1], size)
        labelled.append(files[0])
    if not labelled:
        example = pairs[0].left.with_suffix("").name + "_disp_left.png" if pairs else "NAME_disp_left.png"
        raise SVSError(f"--teacher {teacher}: no teacher map for any of the {len(pairs)} {what} (expected "
                       f"files such as {example} under the images' sub-folders)")
    step = max(1, len(labelled) // TEACHER_SAMPLE)
    sample = labelled[::step][:TEACHER_SAMPLE]
    if not any(read_kitti_disparity(f)[1].any() for f in sample):
        raise SVSError(f"--teacher {teacher}: the teacher maps hold no disparity (all {len(sample)} "
                       f"checked are 0 everywhere, e.g. {sample[0]})")
    return len(labelled)


def report_teacher_labels(pairs: list, teacher: Path, what: str) -> int:
    """``check_teacher_labels``, then one line saying how many pairs have teacher labels."""
    n = check_teacher_labels(pairs, teacher, what)
    print(f"teacher labels: {n} of {len(pairs)} {what} ({teacher}); SGBM proxies for the rest",
          file=sys.stderr, flush=True)
    return n


def check_real_stage(roots: list[Path], val_roots: list[Path] | None, teacher: Path | None,
                     known_camera: bool) -> None:
    """A real-pairs stage's data before step 1: training pairs exist (with a known camera
    where the stage needs one), held-out folders are disjoint from them, and a teacher
    folder labels some of them (with how many printed)."""
    from svs_model.data.real_pairs import RealPairsDataset

    check_held_out_disjoint(roots, val_roots)
    train = RealPairsDataset(roots, split="train", known_camera=known_camera)
    if teacher is not None:
        report_teacher_labels(train.pairs, teacher, "training pairs")


# ----------------------------------------------------------------------------- options and recipes


def _ignored(option: str, why: str) -> SVSError:
    return SVSError(f"{option} would be ignored: {why}; drop it")


def check_stage_options(stage, *, teacher: Path | None, val_roots: list | None, imagenet: Path | None,
                        vsn_from: str | None, real_only: dict[str, object]) -> None:
    """Refuse options the chosen stage (a ``StageRecipe``) would ignore. ``real_only``:
    {option: value} of the options that act on real pairs only (None = not given)."""
    real = stage.data == "real-pairs"
    if teacher is not None and not real:
        raise _ignored("--teacher", f"{stage.name} trains on {stage.data}, teacher labels are for --data real-pairs")
    if teacher is not None and stage.labels != "teacher":
        raise _ignored("--teacher", f"{stage.name} trains on {stage.labels} labels (teacher labels: preset mobile)")
    if val_roots and not real:
        raise _ignored("--val-root", f"{stage.name} trains on {stage.data}; held-out folders are for "
                       "--data real-pairs")
    for option, value in real_only.items():
        if value is not None and not real:
            raise _ignored(option, f"{stage.name} trains on {stage.data}; it acts on --data real-pairs only")
    if imagenet is not None:
        if not (stage.stage in ("vsn", "smn") and stage.imagenet_init):
            raise _ignored("--imagenet", f"{stage.name} does not start a MobileNetV2 encoder from ImageNet "
                           "(the vsn stages of presets mobile / mobile2 and the smn stage of mobile2 do)")
        if stage.stage == "vsn" and vsn_from is not None:
            raise _ignored("--imagenet", "--vsn-from gives the VSN's initial weights")


def check_recipe_inputs(stages: list, *, real_roots: list[Path] | None, teacher: Path | None,
                        val_roots: list[Path] | None, imagenet: Path | None) -> None:
    """Every stage's inputs before the first stage starts (a missing --imagenet used to be
    found after stage 1), and no input that no stage uses. ``stages``: the ``StageRecipe``s
    that will run, in order."""
    from svs_model.checkpoint import read_checkpoint_info, resolve_checkpoint

    if not stages:
        raise SVSError("this recipe's stages all train on real pairs: give --real DIR (folders of rectified pairs)")
    real = [s for s in stages if s.data == "real-pairs"]
    if teacher is not None and not any(s.labels == "teacher" for s in real):
        raise _ignored("--teacher", "no stage of this recipe trains on teacher labels"
                       + ("" if real else " (the real-photo stages run only with --real)"))
    if val_roots and not real:
        raise _ignored("--val-root", "no stage of this recipe trains on real pairs (give --real)")
    needs_imagenet = [s.name for s in stages if s.imagenet_init and (
        (s.stage == "vsn" and s.vsn_from is None) or (s.stage == "smn" and s.smn_from is None))]
    if imagenet is not None and not needs_imagenet:
        raise _ignored("--imagenet", "no stage of this recipe starts a MobileNetV2 encoder from ImageNet")
    if needs_imagenet and imagenet is None:
        raise SVSError(f"{needs_imagenet[0]} starts a MobileNetV2 encoder from ImageNet: give --imagenet FILE "
                       "(the MobileNetV2 1.0 TFLite file, docs/data.md)")
    if any(s.labels == "teacher" for s in real) and teacher is None:
        name = next(s.name for s in real if s.labels == "teacher")
        raise SVSError(f"{name} trains on teacher labels: give --teacher DIR (the teacher's disparity maps)")
    earlier: set[str] = set()
    for s in stages:
        for option, name in (("vsn_from", s.vsn_from), ("smn_from", s.smn_from)):
            if name and name not in earlier:  # a shipped checkpoint, read before stage 1
                try:
                    read_checkpoint_info(resolve_checkpoint(name))
                except SVSError as e:
                    raise SVSError(f"{s.name} starts from {name} ({option}): {e}") from None
        earlier.add(s.name)
    for known in sorted({s.known_camera for s in real}):
        check_real_stage(list(real_roots or []), val_roots,
                         teacher if any(s.labels == "teacher" and s.known_camera == known for s in real) else None,
                         known)
