"""What a checkpoint was trained on, as the code saw it, for its ``config.json``.

Every claim of the model card ("trained on N real pairs with teacher labels, the KITTI
odometry pairs held out") must be traceable to a checkpoint's config: paths are recorded
relative to their data root (never this machine's absolute paths), with pair counts and a
SHA-256 of the sorted pair list, so two checkpoints can be checked for the same data.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _relative_pairs(roots: list[Path], split: str, known_camera: bool = False,
                    hold_out: tuple[str, ...] = ()) -> list[str]:
    """``<root folder name>/<left image path under the root>`` of every pair of ``split``."""
    from svs_model.data.real_pairs import RealPairsDataset, ShortSequencesError

    out = []
    for root in roots:
        try:
            ds = RealPairsDataset([root], split=split, known_camera=known_camera, hold_out=hold_out,
                                  strict_hold_out=False)
        except ShortSequencesError:
            continue  # a root too short for a held-out range has no val pairs (other errors stand)
        out += [f"{Path(root).name}/{p.left.relative_to(root).as_posix()}" for p in ds.pairs]
    return sorted(out)


def pair_set(roots: list[Path], split: str, known_camera: bool = False, hold_out: tuple[str, ...] = ()) -> dict:
    """{"roots": folder names, "split", "n_pairs", "pairs_sha256"} of real pairs (and the
    ``hold_out`` frame ranges, when any)."""
    pairs = _relative_pairs(roots, split, known_camera, hold_out)
    out = {"roots": [Path(r).name for r in roots], "split": split, "n_pairs": len(pairs),
           "pairs_sha256": hashlib.sha256("\n".join(pairs).encode()).hexdigest()}
    if hold_out:
        out["hold_out"] = list(hold_out)
    return out


def teacher_record(teacher: Path | None, roots: list[Path]) -> dict | None:
    """The teacher folder's name, its MANIFEST.tsv hash when it has one, and how many of
    the pairs under ``roots`` it labels."""
    if teacher is None:
        return None
    from svs_model.data.real_pairs import RealPairsDataset
    from svs_model.data.teacher_labels import teacher_files

    pairs = RealPairsDataset(roots).pairs
    manifest = Path(teacher) / "MANIFEST.tsv"
    return {"name": Path(teacher).name, "manifest_sha256": file_sha256(manifest) if manifest.is_file() else None,
            "pairs_labelled": sum(teacher_files(p.left, teacher) is not None for p in pairs),
            "pairs_total": len(pairs)}


def weights_record(name_or_path: str | os.PathLike | None) -> dict | None:
    """A checkpoint's name (and its config's recorded name) or a weights file's name + hash."""
    if name_or_path is None:
        return None
    p = Path(name_or_path)
    if p.is_file():
        return {"file": p.name, "sha256": file_sha256(p)}
    from svs_model.checkpoint import read_checkpoint_info, resolve_checkpoint

    folder = resolve_checkpoint(name_or_path)
    info = read_checkpoint_info(folder)
    return {"checkpoint": info.get("name") or folder.name,
            "weights_sha256": file_sha256(folder / "model.safetensors")}


def real_pairs_provenance(roots: list[Path], val_roots: list[Path] | None, labels: str,
                          teacher: Path | None, known_camera: bool = False, hold_out: tuple[str, ...] = ()) -> dict:
    """The real-pairs part of a checkpoint's ``training_data`` (``known_camera``, ``hold_out``:
    as the stage filtered and split its pairs)."""
    val_roots = list(val_roots or [])
    return {"train": pair_set(roots, "train", known_camera, hold_out),
            "held_out": pair_set(roots, "val", known_camera, hold_out),
            "held_out_whole": pair_set(val_roots, "all", known_camera) if val_roots else None,
            "known_camera_only": known_camera,
            "labels": labels, "teacher": teacher_record(teacher, [*roots, *val_roots]) if labels == "teacher" else None}
