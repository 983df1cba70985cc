"""Running an exported SVSNet graph in ONNX Runtime or OpenVINO behind ``SVSPipeline``.

Where the .onnx comes from: ``load_pipeline(..., backend=...)`` exports the pipeline's own
weights on first use into a cache folder (``$SVS_CACHE_DIR``, else
``$XDG_CACHE_HOME/svs``, else ``~/.cache/svs``; files under ``onnx/`` keyed by preset,
mode, size, a hash of the weights and the export format), written atomically, so two
processes never read a half-written file. ``onnx_path=`` runs a file made by
``svs export-onnx`` instead; its metadata must name the same preset, input sizes and
weights as the pipeline's checkpoint, or loading fails with one line saying which differs.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_model.runtime import check_backend_precision
from svs_model.runtime.onnx_export import (
    EXPORT_VERSION,
    IDENTITY_KEYS,
    OPSET,
    export_onnx,
    identity_metadata,
    require_module,
)
from svs_model.runtime.onnx_session import (  # noqa: F401  (their old import path)
    OV_PRECISION,
    RUNTIMES,
    OnnxSession,
    installed_runtimes,
    require_runtime,
)


def check_identity(session: OnnxSession, expected: dict[str, str], what: str,
                   mode: str | None = None) -> None:
    """SVSError unless ``session``'s file is an SVS export whose preset, sizes and weights
    are ``expected``'s (``identity_metadata`` of the pipeline's model) and, given ``mode``,
    whose graph serves that mode; ``what`` names the pipeline's weights in the message
    (e.g. "checkpoint tiny-e2e")."""
    meta, path = session.metadata, session.path
    if "format" not in meta:
        raise SVSError(f"{path}: not an SVS export (no svs.* metadata); make one with `svs export-onnx`")
    if meta["format"] != str(EXPORT_VERSION):
        raise SVSError(f"{path}: export format {meta['format']}, this svs reads format {EXPORT_VERSION}; "
                       "re-export it with `svs export-onnx`")
    labels = {"preset": "preset", "vsn_size": "VSN input size", "smn_size": "SMN input size",
              "num_disparities": "number of disparities", "weights_sha256": "weights (sha256)"}
    for key in IDENTITY_KEYS:
        got, want = meta.get(key), expected[key]
        if got != want:
            if key == "weights_sha256":
                got, want = (v[:12] + "..." if v else v for v in (got, want))
            raise SVSError(f"{path}: exported with {labels[key]} {got} (checkpoint {meta.get('checkpoint') or '?'}), "
                           f"but {what} has {want}; export it again with `svs export-onnx`")
    if mode is not None and meta.get("mode") != mode:
        raise SVSError(f"{path}: a graph of mode {meta.get('mode') or '?'}, expected mode {mode}")
    # the graph's own input sizes, in case the metadata was edited
    w, h = (int(v) for v in meta["vsn_size"].split("x"))
    shape = session.input_shapes.get("left_vsn")
    if shape is None or [int(d) for d in shape[2:]] != [h, w]:
        raise SVSError(f"{path}: graph input left_vsn is {shape}, its metadata says {meta['vsn_size']}")


def cache_dir() -> Path:
    """Where exported graphs are kept: $SVS_CACHE_DIR, $XDG_CACHE_HOME/svs or ~/.cache/svs."""
    root = os.environ.get("SVS_CACHE_DIR")
    if root:
        return Path(root) / "onnx"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "svs" / "onnx"


def cache_path(expected: dict[str, str], mode: str) -> Path:
    """The cache file of a graph: preset, mode, VSN size, weights, export format, torch
    (the file's metadata is checked against the same identity, mode included, on load)."""
    import torch

    tool = re.sub(r"[^0-9A-Za-z.]+", "_", f"{EXPORT_VERSION}-{OPSET}-{torch.__version__}")
    return cache_dir() / (f"{expected['preset']}-{mode}-{expected['vsn_size']}-"
                          f"{expected['weights_sha256'][:20]}-f{tool}.onnx")


class OnnxRunner:
    """The networks of an ``SVSPipeline`` as exported graphs: one session per mode, opened
    on first use. ``onnx_path``: a user's export, serving its own mode (and prob_disp
    when it is an svs or stereo_gt_right graph: the VSN outputs are there)."""

    def __init__(self, model, backend: str, precision: str = "fp32", onnx_path: str | Path | None = None,
                 label: str = "the pipeline's weights") -> None:
        check_backend_precision(backend, precision)
        require_runtime(backend)
        self.model, self.backend, self.precision, self.label = model, backend, precision, label
        self.expected = identity_metadata(model, "svs", model.cfg.vsn_size_wh)
        self.sessions: dict[str, OnnxSession] = {}
        self.user_file: OnnxSession | None = None
        if onnx_path is not None:
            session = OnnxSession(onnx_path, backend, precision=precision)
            check_identity(session, self.expected, label)
            self.user_file = session
        else:  # the cache is filled by exporting, which needs onnx: say so now, not mid-run
            require_module("onnx", f"--backend {backend}")

    def session(self, mode: str) -> OnnxSession:
        """The graph that serves ``mode``."""
        if self.user_file is not None:
            have = self.user_file.metadata.get("mode")
            if have == mode or (mode == "prob_disp" and have in ("svs", "stereo_gt_right")):
                return self.user_file
            raise SVSError(f"{self.user_file.path}: exported for mode {have}; mode {mode} needs "
                           f"`svs export-onnx --mode {mode}`")
        if mode not in self.sessions:
            self.sessions[mode] = self._cached_session(mode)
        return self.sessions[mode]

    def _cached_session(self, mode: str) -> OnnxSession:
        path = cache_path(self.expected, mode)
        if path.is_file():
            try:
                session = OnnxSession(path, self.backend, precision=self.precision)
                check_identity(session, self.expected, self.label, mode=mode)
                return session
            except SVSError as e:  # a damaged cache entry is rebuilt, not fatal
                print(f"warning: re-exporting the cached graph ({e})", file=sys.stderr)
        # seconds for tiny, minutes for paper: say why the first frame waits
        print(f"exporting the networks ({mode}) to ONNX once, into {path.parent}", file=sys.stderr)
        try:
            export_onnx(self.model, path, mode=mode, checkpoint=self.label,
                        digest=self.expected["weights_sha256"])
        except SVSError as e:
            from svs_model.io_utils import WriteError

            if isinstance(e, WriteError) or "writable" in str(e) or "cannot create" in str(e):
                raise SVSError(f"{e} (the ONNX cache; set SVS_CACHE_DIR to a writable folder "
                               "with space)") from None
            raise
        session = OnnxSession(path, self.backend, precision=self.precision)
        check_identity(session, self.expected, self.label, mode=mode)
        return session

    def run(self, mode: str, left_vsn: np.ndarray, left_smn: np.ndarray | None = None,
            right_smn: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The graph's outputs (see ``onnx_export``) for float32 NCHW inputs in [0, 1]."""
        session = self.session(mode)
        given = {"left_vsn": left_vsn, "left_smn": left_smn, "right_smn": right_smn}
        feeds = {}
        for name in session.input_names:
            if given.get(name) is None:  # prob_disp through an SMN graph: its SMN outputs go unused
                shape = [left_vsn.shape[0], *session.input_shapes[name][1:]]
                feeds[name] = np.zeros(shape, np.float32)
            else:
                feeds[name] = given[name]
        return session.run(feeds)
