"""Inference: any image size in, a complete ``Prediction`` out (paper Sec. 4.1 protocol).

One path for every preset: the camera is resolved (``svs_model.camera.resolve_camera``),
the image warped into the network's frame (``svs_model.canonical``: the canonical camera's
frame for canonical presets; for the others a plain resize of the whole image, no crop, to
the SMN size and to the VSN size), the networks run, and the disparity is mapped back
(nearest) to the image's pixels, divided by the warp's scale (W_orig / W_net for a resize)
and by the baseline ratio; depth = fx * B / disparity with the image's own camera.

The presets' SMN sizes are multiples of 64, as the SMN's six stride-2 stages need. A
network built for another size goes through ``SVSNet.match``, which pads the pair on the
right and bottom by edge replication to the next multiple of 64 and crops every output
back (the column origin, hence the disparities, is unchanged).
"""

from __future__ import annotations

import copy
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from svs_model.camera import Camera, ResolvedCamera, resolve_camera
from svs_model.canonical import (
    CanonicalWarp,
    canonical_camera,
    canonical_warp,
    check_warp,
    resize_warp,
    unwarp_map,
    warp_image,
)
from svs_model.checkpoint import (
    SHIPPED_DIR,
    checkpoint_config,
    checkpoint_preset,
    load_checkpoint,
    load_parts_from,
)
from svs_model.config import DEFAULT_CHECKPOINT, PRESET_DEFAULT_CHECKPOINTS, SVSConfig, get_preset
from svs_model.errors import SVSError
from svs_model.geometry import disparity_to_depth, resize_rgb
from svs_model.modes import MODE_PARTS, MODES
from svs_model.networks.layers import cast_network
from svs_model.networks.svsnet import SVSNet
from svs_model.prediction import Prediction
from svs_model.runtime import PRECISIONS as PRECISION_NAMES
from svs_model.runtime import check_backend_precision

MIN_SIZE_PX = 32
PRECISIONS = dict(zip(PRECISION_NAMES, (torch.float32, torch.bfloat16), strict=True))


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Validate an (H, W, 3) RGB image, uint8 or float in [0, 1]; returns it as uint8."""
    if not isinstance(image, np.ndarray):
        raise SVSError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise SVSError(f"{name}: expected an (H, W, 3) RGB image, got shape {image.shape}")
    h, w = image.shape[:2]
    if h < MIN_SIZE_PX or w < MIN_SIZE_PX:
        raise SVSError(f"{name}: image is {w}x{h}, at least {MIN_SIZE_PX}x{MIN_SIZE_PX} needed")
    if image.dtype == np.uint8:
        return image
    if not np.issubdtype(image.dtype, np.floating):
        raise SVSError(f"{name}: expected uint8 or float pixels, got {image.dtype}")
    if not np.isfinite(image).all():
        raise SVSError(f"{name}: contains NaN or inf values")
    if image.min() < 0.0 or image.max() > 1.0:
        raise SVSError(f"{name}: float images must lie in [0, 1], got [{image.min():.3g}, {image.max():.3g}]")
    return np.round(image * 255.0).astype(np.uint8)


def to_tensor(images: list[np.ndarray], device: torch.device) -> torch.Tensor:
    """[(h, w, 3) uint8] -> (B, 3, h, w) float32 in [0, 1], channels_last like the model."""
    batch = torch.from_numpy(np.stack(images)).to(device)
    return batch.permute(0, 3, 1, 2).float().div_(255.0).contiguous(memory_format=torch.channels_last)


def to_uint8_rgb(batch: torch.Tensor) -> np.ndarray:
    """(B, 3, h, w) in [0, 1] -> (B, h, w, 3) uint8."""
    return (batch.clamp(0, 1) * 255.0).round().byte().permute(0, 2, 3, 1).cpu().numpy()


@dataclass
class SVSPipeline:
    """A loaded SVSNet plus the pre/post-processing around it.

    Attributes: model (eval mode, channels_last), config (SVSConfig), info (checkpoint info
    dicts), device, precision: ``"fp32"``, or ``"bf16"``: the convolutions' weights and
    activations in bfloat16, the softmax, the selection layer and the grouped deconvolutions
    in float32; 2-3x faster convolutions on CPUs with AMX, and about 0.5 % of disparity
    error (tests/test_pipeline.py). A model in the other dtype is copied and cast.
    backend: ``"torch"``, or ``"onnxruntime"`` / ``"openvino"``: the networks run as one
    exported ONNX graph (``svs_model.runtime``; float32 model kept for the export, CPU only;
    bf16 only in OpenVINO); everything around them is the same code.
    onnx_path: with an ONNX backend, a file from ``svs export-onnx`` to run (it must match
    the weights); None exports into the cache on first use.
    """

    model: SVSNet
    config: SVSConfig
    info: dict
    device: torch.device
    precision: str = "fp32"
    backend: str = "torch"
    onnx_path: str | None = None

    def __post_init__(self) -> None:
        check_backend_precision(self.backend, self.precision, cli=False)
        self.runner = None
        if self.backend != "torch":
            from svs_model.runtime.backends import OnnxRunner

            if self.device.type != "cpu":
                raise SVSError(f"--backend {self.backend} runs on the CPU; --device {self.device} "
                               "is for --backend torch")
            ckpt = self.info.get("checkpoint", {}).get("path")
            label = f"checkpoint {Path(ckpt).name}" if ckpt else "the pipeline's weights"
            self.runner = OnnxRunner(self.model, self.backend, self.precision, self.onnx_path, label)
            return
        if self.onnx_path is not None:
            raise SVSError("--onnx needs --backend onnxruntime or openvino")
        dtype = PRECISIONS[self.precision]
        if self.model.smn.input_dtype != dtype:  # the dtype the SMN runs in
            self.model = cast_network(copy.deepcopy(self.model), dtype)

    def predict(self, image_rgb_uint8: np.ndarray, right: np.ndarray | None = None,
                camera: Camera | ResolvedCamera | None = None, mode: str = "svs") -> Prediction:
        """One frame. image: (H, W, 3) uint8 RGB (float in [0, 1] accepted); right: the real
        right view (same size) for ``stereo_gt_right``; camera: of the original image
        (rescaled if its size differs; a ``ResolvedCamera`` keeps its source, a bare
        ``Camera`` counts as a calibration, None takes ``resolve_camera``'s default).
        Returns a Prediction with every field filled."""
        return self.predict_batch([image_rgb_uint8], None if right is None else [right],
                                  None if camera is None else [camera], mode)[0]

    def resolve(self, image: np.ndarray, camera: Camera | ResolvedCamera | None) -> ResolvedCamera:
        """The ResolvedCamera of ``image`` (H, W, 3) for ``camera`` as ``predict`` takes it."""
        ih, iw = image.shape[:2]
        if camera is None:
            return resolve_camera(iw, ih)
        if isinstance(camera, Camera):
            camera = ResolvedCamera(camera, "calibration", "camera given to SVSPipeline")
        return camera.resized(iw, ih)

    def network_warp(self, camera: Camera) -> CanonicalWarp:
        """The warp of an image taken with ``camera`` (its size: the image's) into the SMN's
        frame: the canonical camera's (grown) frame for canonical presets, else a plain
        resize to the SMN size. SVSError for a camera the frame cannot serve (``check_warp``)."""
        size = (camera.width, camera.height)
        if not self.config.canonical:
            return resize_warp(size, self.config.smn_size_wh)
        canonical = canonical_camera(*self.config.smn_size_wh)
        return check_warp(canonical_warp(camera, canonical, extend=True))

    def predict_batch(self, images: list[np.ndarray], rights: list[np.ndarray] | None = None,
                      cameras: list[Camera | ResolvedCamera | None] | None = None,
                      mode: str = "svs") -> list[Prediction]:
        """Several frames; those whose network frames have one size run as one batched forward.

        The one inference path (docs/method.md): resolve the camera -> warp into the network's
        frame (``network_warp``: a plain resize is a warp with no shift) -> VSN (the frame at
        1 / smn_scale) and SMN -> disparity unwarped (nearest) to the image's pixels and its
        own baseline -> depth = fx * B / d with the image's camera."""
        t0 = time.perf_counter()
        if mode not in MODES:
            raise SVSError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if not images:
            return []
        images = [check_image(im, f"image {i}") for i, im in enumerate(images)]
        if mode == "stereo_gt_right":
            if rights is None or len(rights) != len(images):
                raise SVSError("mode 'stereo_gt_right' needs the real right view of every image (right=...)")
            rights = [check_image(r, f"right view {i}") for i, r in enumerate(rights)]
            for i, (im, r) in enumerate(zip(images, rights, strict=True)):
                if r.shape != im.shape:
                    raise SVSError(f"right view {i}: size {r.shape[1]}x{r.shape[0]} differs from the "
                                   f"left image's {im.shape[1]}x{im.shape[0]}")
        cameras = list(cameras) if cameras is not None else [None] * len(images)
        if len(cameras) != len(images):
            raise SVSError(f"got {len(cameras)} cameras for {len(images)} images")
        resolved = [self.resolve(im, cam) for im, cam in zip(images, cameras, strict=True)]
        warps = [self.network_warp(r.camera) for r in resolved]  # every camera checked before any work
        s = self.config.smn_scale
        groups: dict[tuple[int, int], list[int]] = {}
        for i, w in enumerate(warps):
            groups.setdefault(w.frame_wh, []).append(i)
        preds: list[Prediction | None] = [None] * len(images)
        for index in groups.values():
            batch = self._predict_group([images[i] for i in index],
                                        None if rights is None else [rights[i] for i in index],
                                        [resolved[i] for i in index], [warps[i] for i in index], mode, s)
            for i, p in zip(index, batch, strict=True):
                preds[i] = p
        total = (time.perf_counter() - t0) * 1e3 / len(images)
        for p in preds:
            p.timings_ms["total"] = total
        return preds

    def _predict_group(self, images: list[np.ndarray], rights: list[np.ndarray] | None,
                       resolved: list[ResolvedCamera], warps: list[CanonicalWarp], mode: str,
                       s: int) -> list[Prediction]:
        """Frames whose warps share one frame size: one forward; see ``predict_batch``."""
        t0 = time.perf_counter()
        vsn_warps = [w.scaled(1 / s) for w in warps]
        smn_frames = [warp_image(im, w) for im, w in zip(images, warps, strict=True)]
        # The VSN's input as each preset trained: the photo resized to the VSN size (augment.py)
        # for a plain resize, the SMN frame halved for the canonical camera (canonical_sample);
        # the canonical checkpoints lose 0.37 px EPE on KITTI 2015's frame when fed the photo warped directly.
        left_vsn = to_tensor([resize_rgb(f, *vw.frame_wh) if self.config.canonical else warp_image(im, vw)
                              for im, f, vw in zip(images, smn_frames, vsn_warps, strict=True)], self.device)
        left_smn = right_smn = None
        if mode != "prob_disp":
            left_smn = to_tensor(smn_frames, self.device)
            if mode == "stereo_gt_right":
                right_smn = to_tensor([warp_image(r, w) for r, w in zip(rights, warps, strict=True)], self.device)
        t1 = time.perf_counter()
        vsn_out, smn_out, t_vsn = self._run_networks(mode, left_vsn, left_smn, right_smn)
        t2 = time.perf_counter()
        prob = vsn_out["prob"].float().cpu().numpy()
        prob_disp = vsn_out["prob_disparity"][:, 0].float().cpu().numpy()
        if mode == "stereo_gt_right":
            right_views = [warp_image(r, w) for r, w in zip(rights, vsn_warps, strict=True)]
        else:
            right_views = to_uint8_rgb(vsn_out["right"])
        if smn_out is not None:
            net_disp = smn_out["disparity"][:, 0].float().cpu().numpy()
            pyramids = [[lvl[i, 0].float().cpu().numpy() for lvl in smn_out["pyramid"]] for i in range(len(images))]
        else:
            net_disp, pyramids = prob_disp, [[] for _ in images]
        # the networks' disparity is for the canonical baseline (mono, canonical presets) or
        # the image's own (resized presets; stereo on a real right view): d = d_net / sx * B / B_net
        canonical_baseline = canonical_camera(*self.config.smn_size_wh).baseline_m if self.config.canonical else None
        preds = []
        for i, im in enumerate(images):
            cam = resolved[i].camera
            net_warp = warps[i] if smn_out is not None else vsn_warps[i]
            baseline_net = canonical_baseline if canonical_baseline and mode != "stereo_gt_right" else cam.baseline_m
            ratio = cam.baseline_m / baseline_net
            disparity_px = unwarp_map(net_disp[i], net_warp) * np.float32(ratio / net_warp.sx)
            preds.append(Prediction(
                image=im, right_view=right_views[i], prob_volume=prob[i], prob_disparity=prob_disp[i],
                disparity_px=disparity_px.astype(np.float32), pyramid=pyramids[i], camera=cam,
                depth_m=disparity_to_depth(disparity_px, cam.fx, cam.baseline_m), mode=mode,
                net_size_wh=vsn_warps[i].frame_wh, net_warp=vsn_warps[i],
                channel_px=(cam.baseline_m / (canonical_baseline or cam.baseline_m)) / vsn_warps[i].sx,
                resolved_camera=resolved[i], timings_ms={}))
        t3 = time.perf_counter()
        n = len(images)
        # an ONNX backend runs both networks as one graph: all of it is under "vsn"
        timings = {"preprocess": (t1 - t0) * 1e3 / n, "vsn": (t_vsn - t1) * 1e3 / n,
                   "smn": (t2 - t_vsn) * 1e3 / n, "postprocess": (t3 - t2) * 1e3 / n}
        for p in preds:
            p.timings_ms = dict(timings)
        return preds

    def _run_networks(self, mode: str, left_vsn: torch.Tensor, left_smn: torch.Tensor | None,
                      right_smn: torch.Tensor | None) -> tuple[dict, dict | None, float]:
        """(VSN outputs, SMN outputs or None, perf_counter when the VSN finished) of one
        batch, on the pipeline's backend. The exported graphs have the config's sizes: a
        grown canonical frame runs in torch."""
        if self.runner is not None and tuple(left_vsn.shape[-2:]) == self.config.vsn_size_wh[::-1]:
            vsn_out, smn_out = self._run_graph(mode, left_vsn, left_smn, right_smn)
            return vsn_out, smn_out, time.perf_counter()
        with torch.inference_mode():
            vsn_out = self.model.synthesize(left_vsn)
            t_vsn = time.perf_counter()
            if mode == "prob_disp":
                return vsn_out, None, t_vsn
            if mode == "svs":
                right_smn = self.model.upsample(vsn_out["right"])
            return vsn_out, self.model.match(left_smn, right_smn), t_vsn

    def _run_graph(self, mode: str, left_vsn: torch.Tensor, left_smn: torch.Tensor | None,
                   right_smn: torch.Tensor | None) -> tuple[dict, dict | None]:
        """The exported graph in place of the two networks: the same dicts of tensors as
        ``synthesize`` / ``match`` (from the runtime's arrays, not copied)."""
        def array(t: torch.Tensor | None) -> np.ndarray | None:
            return None if t is None else t.contiguous().numpy()  # NCHW float32

        out = {k: torch.from_numpy(v) for k, v in
               self.runner.run(mode, array(left_vsn), array(left_smn), array(right_smn)).items()}
        vsn_out = {"prob": out["prob_volume"], "right": out["right_view"], "prob_disparity": out["prob_disparity"]}
        if mode == "prob_disp":
            return vsn_out, None
        levels = int(self.runner.session(mode).metadata["pyramid_levels"])
        return vsn_out, {"disparity": out["disparity"], "pyramid": [out[f"pyramid_{i}"] for i in range(levels)]}


def require_parts(mode: str, checkpoint: str | None, vsn_from: str | None = None,
                  smn_from: str | None = None, option: str = "--mode", hint: str | None = None,
                  allow_none: bool = True) -> None:
    """Refuse a ``mode`` whose network parts (``MODE_PARTS``) none of the given checkpoints
    holds, e.g. a ``vsn``-stage checkpoint for ``svs`` mode (reads config.json only). No
    checkpoint at all passes with ``allow_none``: ``load_pipeline`` warns about random
    weights itself. The one rule of ``svs predict``, ``svs eval`` and the viewers."""
    from svs_model.checkpoint import read_checkpoint_info, resolve_checkpoint

    if checkpoint is None and vsn_from is None and smn_from is None and allow_none:
        return
    have: set[str] = set()
    what = []
    if checkpoint is not None:
        info = read_checkpoint_info(resolve_checkpoint(checkpoint))
        have |= set(info["parts"])
        what.append(f"{checkpoint} is stage {info['stage']!r}")
    if vsn_from is not None:
        have.add("vsn")
    if smn_from is not None:
        have |= {"upsample", "smn"}
    needed = MODE_PARTS[mode]
    if all(p in have for p in needed):
        return
    if hint is None:
        runnable = [m for m in MODES if all(p in have for p in MODE_PARTS[m])]
        hint = "give an e2e checkpoint" + (f", or {option} {' / '.join(runnable)}" if runnable else "")
    raise SVSError(f"{option} {mode} needs trained {'+'.join(p for p in needed if p != 'upsample')} "
                   f"weights ({'; '.join(what) or 'no checkpoint given'}): {hint}")


def default_checkpoint(preset: str | None) -> str | None:
    """The shipped checkpoint a run without one uses: ``DEFAULT_CHECKPOINT`` for no preset or
    its own; for another preset its end-to-end checkpoint in ``PRESET_DEFAULT_CHECKPOINTS``
    (``mobile``: mobile-real-e2e, ``tiny``: the synth-trained ``SYNTH_CHECKPOINT``); else None."""
    for name in PRESET_DEFAULT_CHECKPOINTS:
        if (SHIPPED_DIR / name / "config.json").is_file() and preset in (None, checkpoint_preset(name)):
            return name
    return None


def load_pipeline(checkpoint_dir: str | None = None, preset: str | None = None, device: str = "cpu",
                  vsn_from: str | None = None, smn_from: str | None = None,
                  precision: str = "fp32", backend: str = "torch",
                  onnx_path: str | None = None) -> SVSPipeline:
    """Build the inference pipeline.

    checkpoint_dir: a checkpoint folder or shipped name; None -> ``default_checkpoint(preset)``
        when it exists (preset tiny), else random weights with a one-line warning.
    preset: the preset the checkpoints must be for (None: take the checkpoint's).
    vsn_from / smn_from: stage checkpoints whose VSN / SMN(+upsample) weights replace those
        of ``checkpoint_dir`` (e.g. tiny-vsn + tiny-smn = "SVS without finetuning").
    precision: ``"fp32"`` (default) or ``"bf16"`` (see SVSPipeline).
    backend: ``"torch"`` (default), ``"onnxruntime"`` or ``"openvino"``; onnx_path: an
        exported file for those (default: export into the cache; see SVSPipeline).
    """
    check_backend_precision(backend, precision, cli=False)
    if backend != "torch":
        from svs_model.runtime.backends import require_runtime

        require_runtime(backend)  # before minutes of checkpoint loading
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise SVSError(f"device {device!r} is not valid ({e})") from None
    try:  # a device torch knows but this machine lacks (cuda without CUDA) asserts later
        torch.empty(0, device=dev)
    except (RuntimeError, AssertionError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise SVSError(f"--device {device}: not available on this machine ({first})") from None
    infos: dict = {}
    if checkpoint_dir is None and vsn_from is None and smn_from is None:
        checkpoint_dir = default_checkpoint(preset)
        if checkpoint_dir is None:
            why = (f"no shipped checkpoint for preset {preset!r}" if preset is not None
                   else f"no shipped {DEFAULT_CHECKPOINT}")
            print(f"warning: no checkpoint given and {why}; using random weights "
                  f"(preset {preset or 'tiny'})", file=sys.stderr)
    if checkpoint_dir is not None:
        model, infos["checkpoint"] = load_checkpoint(checkpoint_dir, preset=preset)
    elif vsn_from is not None or smn_from is not None:
        # Stage checkpoints only: each decides the config of the parts it brings, and the
        # first one the rest (canonical): a saved model never reads config.py's presets.
        cfg = checkpoint_config(vsn_from or smn_from)
        if vsn_from is not None:
            cfg = replace(cfg, vsn=checkpoint_config(vsn_from).vsn)
        if smn_from is not None:
            smn_cfg = checkpoint_config(smn_from)
            cfg = replace(cfg, smn=smn_cfg.smn, smn_scale=smn_cfg.smn_scale)
        model = SVSNet(cfg)
    else:
        model = SVSNet(get_preset(preset or "tiny"))
    preset = model.cfg.preset
    if vsn_from is not None:
        infos["vsn"] = load_parts_from(model, vsn_from, ("vsn",), preset=preset)
    if smn_from is not None:
        infos["smn"] = load_parts_from(model, smn_from, ("upsample", "smn"), preset=preset)
    # channels_last: oneDNN's convolutions are ~1.5x faster on it for these narrow layers.
    model = model.to(dev).to(memory_format=torch.channels_last).eval()
    if backend == "torch":  # an ONNX backend exports the float32 weights
        cast_network(model, PRECISIONS[precision])  # in place: SVSPipeline then copies nothing
    return SVSPipeline(model=model, config=model.cfg, info=infos, device=dev, precision=precision,
                       backend=backend, onnx_path=onnx_path)
