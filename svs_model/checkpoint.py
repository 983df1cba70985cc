"""Checkpoints: one folder with ``model.safetensors`` (weights, never pickled) and
``config.json`` (preset, stage, the full SVSConfig, which parts the weights cover, and
training metadata). A stage checkpoint holds only its parts:

    "vsn" -> vsn.*            "smn" -> upsample.*, smn.*            "e2e" -> everything

Shipped checkpoints (package data) resolve by name: ``tiny-e2e`` -> svs_model/weights/tiny-e2e.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import torch

from svs_model.config import SVSConfig
from svs_model.errors import SVSError
from svs_model.io_utils import apply_default_mode
from svs_model.networks.svsnet import STAGE_PARTS, SVSNet

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
FORMAT_VERSION = 1
SHIPPED_DIR = Path(__file__).resolve().parent / "weights"
HOW_TO_GET = ("shipped checkpoints live in svs_model/weights/ (reinstall the package with "
              "`pip install -e .` to restore them, or train one: `svs train recipe --preset tiny`)")


def shipped_names() -> list[str]:
    """Names of the checkpoints shipped in svs_model/weights/."""
    if not SHIPPED_DIR.is_dir():
        return []
    return sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / CONFIG_FILE).is_file())


def resolve_checkpoint(name_or_folder: str | os.PathLike) -> Path:
    """A checkpoint folder, or a shipped name such as ``tiny-e2e`` -> its package folder."""
    path = Path(name_or_folder)
    if path.is_dir():
        if not (path / CONFIG_FILE).is_file() or not (path / WEIGHTS_FILE).is_file():
            raise SVSError(f"{path}: not a checkpoint folder (needs {CONFIG_FILE} and {WEIGHTS_FILE})")
        return path
    shipped = SHIPPED_DIR / str(name_or_folder)
    if path.name == str(name_or_folder) and (shipped / CONFIG_FILE).is_file():
        return shipped
    names = ", ".join(shipped_names()) or "none installed"
    raise SVSError(f"checkpoint {str(name_or_folder)!r} not found (shipped: {names}); {HOW_TO_GET}")


def part_of(tensor_name: str) -> str:
    return tensor_name.split(".", 1)[0]


def part_state_dict(model: SVSNet, parts: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """The model's state dict restricted to ``parts`` (contiguous CPU tensors)."""
    return {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items() if part_of(k) in parts}


def save_checkpoint(folder: str | os.PathLike, model: SVSNet, stage: str, meta: dict | None = None) -> Path:
    """Write ``model``'s ``stage`` parts to ``folder`` atomically (a temp folder beside it,
    renamed into place; an existing checkpoint there is replaced only once the new one is
    complete).

    meta: extra JSON-serialisable fields, e.g. step, metrics, training_data.
    """
    from safetensors.torch import save_file

    if stage not in STAGE_PARTS:
        raise SVSError(f"checkpoint stage must be one of {', '.join(STAGE_PARTS)}, got {stage!r}")
    folder = Path(folder)
    parts = STAGE_PARTS[stage]
    info = {"step": None, "metrics": {}, "training_data": None, **(meta or {})}
    info.update({"format_version": FORMAT_VERSION, "preset": model.cfg.preset, "stage": stage,
                 "config": model.cfg.to_dict(), "parts": list(parts)})
    try:
        text = json.dumps(info, indent=2, sort_keys=True, default=str)
    except (TypeError, ValueError) as e:
        raise SVSError(f"{folder}: checkpoint metadata is not JSON-serialisable ({e})") from None
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    except OSError as e:
        raise SVSError(f"{folder}: cannot create checkpoint folder ({e.strerror})") from None
    try:
        save_file(part_state_dict(model, parts), str(tmp / WEIGHTS_FILE),
                  metadata={"preset": model.cfg.preset, "stage": stage})
        (tmp / CONFIG_FILE).write_text(text + "\n")
        apply_default_mode(tmp)
        old = None
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old.{os.getpid()}")
            os.replace(folder, old)
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def read_checkpoint_info(folder: Path) -> dict:
    """config.json of a checkpoint folder, validated."""
    try:
        info = json.loads((folder / CONFIG_FILE).read_text())
    except (OSError, ValueError) as e:  # ValueError: bad JSON or not UTF-8
        raise SVSError(f"{folder / CONFIG_FILE}: cannot read checkpoint config ({e})") from None
    if not isinstance(info, dict):
        raise SVSError(f"{folder / CONFIG_FILE}: checkpoint config must be a JSON object")
    for key in ("preset", "stage", "config", "parts"):
        if key not in info:
            raise SVSError(f"{folder / CONFIG_FILE}: checkpoint config lacks {key!r}")
    if (not isinstance(info["stage"], str) or info["stage"] not in STAGE_PARTS
            or not isinstance(info["parts"], list) or tuple(info["parts"]) != STAGE_PARTS[info["stage"]]):
        raise SVSError(f"{folder / CONFIG_FILE}: stage {info['stage']!r} with parts {info['parts']} is not valid")
    try:  # here, so the message names the file (SVSConfig.from_dict does not know it)
        SVSConfig.from_dict(info["config"])
    except (SVSError, AttributeError, TypeError, ValueError) as e:
        prefix = "model config is malformed "
        detail = str(e).removeprefix(prefix) if str(e).startswith(prefix) else f"({e})"
        raise SVSError(f"{folder / CONFIG_FILE}: model config is malformed {detail}") from None
    return info


def checkpoint_config(name_or_folder: str | os.PathLike) -> SVSConfig:
    """The SVSConfig stored in a checkpoint (no weights read)."""
    return SVSConfig.from_dict(read_checkpoint_info(resolve_checkpoint(name_or_folder))["config"])


def checkpoint_preset(name_or_folder: str | os.PathLike) -> str:
    """The preset name stored in a checkpoint."""
    return read_checkpoint_info(resolve_checkpoint(name_or_folder))["preset"]


def read_weights(folder: Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(str(folder / WEIGHTS_FILE))
    except (SafetensorError, OSError, ValueError) as e:
        raise SVSError(f"{folder / WEIGHTS_FILE}: cannot read weights ({e})") from None


def load_parts(model: SVSNet, folder: Path, state: dict[str, torch.Tensor], parts: tuple[str, ...]) -> None:
    """Copy ``state`` into ``model``'s ``parts``: every tensor those parts own must be present
    with the model's shape, and nothing else may be there (errors name the tensor)."""
    expected = {k: v for k, v in model.state_dict().items() if part_of(k) in parts}
    for name in state:
        if name not in expected:
            raise SVSError(f"{folder / WEIGHTS_FILE}: unexpected tensor {name!r} (not in parts {list(parts)})")
    for name, ref in expected.items():
        if name not in state:
            raise SVSError(f"{folder / WEIGHTS_FILE}: tensor {name!r} missing (expected shape {tuple(ref.shape)})")
        if tuple(state[name].shape) != tuple(ref.shape):
            raise SVSError(f"{folder / WEIGHTS_FILE}: tensor {name!r} has shape {tuple(state[name].shape)}, "
                           f"expected {tuple(ref.shape)}")
    model.load_state_dict(state, strict=False)


def check_expectation(folder: Path, info: dict, preset: str | None, stage: str | tuple[str, ...] | None) -> None:
    if preset is not None and info["preset"] != preset:
        raise SVSError(f"{folder}: checkpoint is for preset {info['preset']!r}, expected {preset!r}")
    stages = (stage,) if isinstance(stage, str) else stage
    if stages is not None and info["stage"] not in stages:
        raise SVSError(f"{folder}: checkpoint is stage {info['stage']!r}, expected {' or '.join(stages)}")


def load_checkpoint(name_or_folder: str | os.PathLike, preset: str | None = None,
                    stage: str | tuple[str, ...] | None = None, device: str = "cpu") -> tuple[SVSNet, dict]:
    """Build an SVSNet from a checkpoint's own config and load its parts (the other parts
    keep their fresh initialisation).

    Returns (model in eval mode on ``device``, info) where info is config.json plus
    ``"path"``. Raises SVSError for a wrong preset / stage or any missing / mis-shaped /
    unexpected tensor (naming it).
    """
    folder = resolve_checkpoint(name_or_folder)
    info = read_checkpoint_info(folder)
    check_expectation(folder, info, preset, stage)
    cfg = SVSConfig.from_dict(info["config"])
    if cfg.preset != info["preset"]:
        raise SVSError(f"{folder / CONFIG_FILE}: preset {info['preset']!r} disagrees with its config ({cfg.preset!r})")
    model = SVSNet(cfg)
    load_parts(model, folder, read_weights(folder), tuple(info["parts"]))
    info = {**info, "path": str(folder)}
    return model.to(device).eval(), info


def load_parts_from(model: SVSNet, name_or_folder: str | os.PathLike, parts: tuple[str, ...],
                    preset: str | None = None) -> dict:
    """Load only ``parts`` of a checkpoint (which must hold them) into an existing model whose
    config for those parts matches. Returns the checkpoint's info."""
    folder = resolve_checkpoint(name_or_folder)
    info = read_checkpoint_info(folder)
    check_expectation(folder, info, preset, None)
    missing = [p for p in parts if p not in info["parts"]]
    if missing:
        raise SVSError(f"{folder}: stage {info['stage']!r} checkpoint has no {', '.join(missing)} weights")
    cfg = SVSConfig.from_dict(info["config"])
    # A BatchNorm-stage VSN continues without BN (paper Sec. 4.2; docs/method.md): its BN is folded into the convs.
    fold_bn = ("vsn" in parts and cfg.vsn.batchnorm and not model.cfg.vsn.batchnorm
               and replace(cfg.vsn, batchnorm=False) == model.cfg.vsn)
    for part in parts:
        key = {"vsn": "vsn", "smn": "smn", "upsample": "smn_scale"}[part]
        if getattr(cfg, key) != getattr(model.cfg, key) and not (part == "vsn" and fold_bn):
            raise SVSError(f"{folder}: its {part} config differs from the model's ({key})")
    state = {k: v for k, v in read_weights(folder).items() if part_of(k) in parts}
    if fold_bn:
        from svs_model.networks.vsn import ViewSynthesisNet, fold_batchnorm

        with_bn = ViewSynthesisNet(cfg.vsn)
        try:
            with_bn.load_state_dict({k[len("vsn."):]: v for k, v in state.items() if part_of(k) == "vsn"})
        except RuntimeError as e:
            raise SVSError(f"{folder / WEIGHTS_FILE}: {str(e).splitlines()[0]}") from None
        folded = fold_batchnorm(with_bn.eval()).state_dict()
        state = {**{k: v for k, v in state.items() if part_of(k) != "vsn"},
                 **{f"vsn.{k}": v for k, v in folded.items()}}
    load_parts(model, folder, state, parts)
    return {**info, "path": str(folder), "batchnorm_folded": fold_bn}
