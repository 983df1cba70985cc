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

import importlib.util
import os
import re
import sys
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_model.runtime import BACKENDS, INSTALL_HINT

RUNTIMES = ("onnxruntime", "openvino")
OV_PRECISION = {"fp32": "f32", "bf16": "bf16"}


def installed_runtimes() -> list[str]:
    """The ONNX runtimes that can be imported here, fastest-to-start first."""
    return [name for name in RUNTIMES if importlib.util.find_spec(name) is not None]


def require_runtime(backend: str):
    """The runtime's module, or one SVSError line saying what to install."""
    if backend not in RUNTIMES:
        raise SVSError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    try:
        return importlib.import_module(backend)
    except ImportError:
        raise SVSError(f"--backend {backend} needs the {backend} package, which is not installed: "
                       f"{INSTALL_HINT[backend]}") from None


def _first_line(e: BaseException) -> str:
    """The line of a runtime's exception that says what is wrong: OpenVINO's start with
    "Exception from src/...cpp:N:" location lines, then the reason."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    reasons = [line for line in lines if not line.startswith(("Exception from ", "Check '"))]
    text = (reasons or lines or [type(e).__name__])[0]
    return text.split(" Please check", 1)[0][:300]


class OnnxSession:
    """One .onnx file compiled for the CPU by ``backend`` ("onnxruntime" or "openvino").

    Attributes: path, backend, metadata ({key: value} of its ``svs.*`` metadata_props, the
    prefix removed), input_names, output_names, input_shapes ({name: [dims]}, the batch
    axis as a str). ``run({name: float32 array}) -> {name: float32 array}``.
    threads: intra-op threads (default: torch's when torch is loaded, else the runtime's).
    precision: "fp32", or "bf16" (OpenVINO only: its CPU plugin's bfloat16 inference).
    """

    def __init__(self, path: str | Path, backend: str, threads: int | None = None,
                 precision: str = "fp32") -> None:
        self.path, self.backend = Path(path), backend
        if precision not in OV_PRECISION:
            raise SVSError(f"precision must be one of {', '.join(OV_PRECISION)}, got {precision!r}")
        if precision != "fp32" and backend != "openvino":
            raise SVSError(f"--precision {precision} is not available with --backend {backend} "
                           "(float32 only); use --backend openvino or torch")
        runtime = require_runtime(backend)
        if not self.path.is_file():
            raise SVSError(f"{self.path}: ONNX file not found")
        if threads is None and "torch" in sys.modules:
            threads = sys.modules["torch"].get_num_threads()
        from svs_model.io_utils import captured_native_stderr

        try:
            # OpenVINO's frontends (TensorFlow's absl logging among them) print their own
            # lines while they try to read a file that is not a model: the one error line
            # below says it
            with captured_native_stderr():
                if backend == "onnxruntime":
                    self._open_onnxruntime(runtime, threads)
                else:
                    self._open_openvino(runtime, threads, precision)
        except SVSError:
            raise
        except Exception as e:  # the runtimes raise their own types for unreadable files
            raise SVSError(f"{self.path}: not a valid ONNX model ({_first_line(e)})") from None

    def _open_onnxruntime(self, ort, threads: int | None) -> None:
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # warnings about unused initialisers etc. are not ours
        if threads:
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        # idle workers sleep instead of spinning: on a shared 2-core machine spinning threads
        # that get preempted made the tiny graph 1.5-2x slower (the same as OMP_WAIT_POLICY)
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self._session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        custom = self._session.get_modelmeta().custom_metadata_map
        self.metadata = {k[4:]: v for k, v in custom.items() if k.startswith("svs.")}
        self.input_names = [i.name for i in self._session.get_inputs()]
        self.output_names = [o.name for o in self._session.get_outputs()]
        self.input_shapes = {i.name: list(i.shape) for i in self._session.get_inputs()}

    def _open_openvino(self, ov, threads: int | None, precision: str) -> None:
        self._core = ov.Core()
        self._model = self._core.read_model(str(self.path))
        # the ONNX file's metadata_props, as OpenVINO keeps them
        framework = self._model.get_rt_info()["framework"] if self._model.has_rt_info("framework") else {}
        self.metadata = {}
        for key in list(framework):
            if str(key).startswith("svs."):
                value = self._model.get_rt_info(["framework", key])
                self.metadata[str(key)[4:]] = value.astype(str) if hasattr(value, "astype") else str(value)
        self.input_names = [i.get_any_name() for i in self._model.inputs]
        self.output_names = [n for o in self._model.outputs for n in sorted(o.get_names())]
        self.input_shapes = {i.get_any_name(): [d.get_length() if d.is_static else "batch"
                                                for d in i.get_partial_shape()] for i in self._model.inputs}
        self._config = {"INFERENCE_PRECISION_HINT": OV_PRECISION[precision], "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            self._config["INFERENCE_NUM_THREADS"] = int(threads)
        self._compiled: dict[int, tuple] = {}
        self._compile(1)  # fail on a model the CPU plugin cannot compile at load time

    def _compile(self, batch: int):
        """One compiled model per batch size: with static shapes the CPU plugin ran the tiny
        graph ~20 % faster than with the file's dynamic batch axis."""
        if batch not in self._compiled:
            model = self._model.clone()
            model.reshape({i.get_any_name(): [batch, *i.get_partial_shape()[1:].to_shape()]
                           for i in model.inputs})
            compiled = self._core.compile_model(model, "CPU", self._config)
            self._compiled[batch] = (compiled, compiled.create_infer_request())
        return self._compiled[batch]

    def run(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Inputs by name (float32, NCHW, C-contiguous) -> every output by name."""
        feeds = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in feeds.items()}
        if set(feeds) != set(self.input_names):
            raise SVSError(f"{self.path}: the graph takes inputs {', '.join(self.input_names)}, "
                           f"got {', '.join(feeds)}")
        if self.backend == "onnxruntime":
            return dict(zip(self.output_names, self._session.run(self.output_names, feeds), strict=True))
        batch = next(iter(feeds.values())).shape[0]
        _, request = self._compile(batch)
        results = request.infer(feeds)
        # copies: the request's output buffers are reused by the next call
        return {name: np.array(value) for port, value in results.items() for name in port.get_names()}


def check_identity(session: OnnxSession, expected: dict[str, str], what: str) -> None:
    """SVSError unless ``session``'s file is an SVS export whose preset, sizes and weights
    are ``expected``'s (``identity_metadata`` of the pipeline's model); ``what`` names the
    pipeline's weights in the message (e.g. "checkpoint tiny-e2e")."""
    from svs_model.runtime.onnx_export import EXPORT_VERSION, IDENTITY_KEYS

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
    """The cache file of a graph: preset, mode, VSN size, weights, export format, torch."""
    import torch

    from svs_model.runtime.onnx_export import EXPORT_VERSION, OPSET

    tool = re.sub(r"[^0-9A-Za-z.]+", "_", f"{EXPORT_VERSION}-{OPSET}-{torch.__version__}")
    return cache_dir() / (f"{expected['preset']}-{mode}-{expected['vsn_size']}-"
                          f"{expected['weights_sha256'][:20]}-f{tool}.onnx")


class OnnxRunner:
    """The networks of an ``SVSPipeline`` as exported graphs: one session per mode, opened
    on first use. ``onnx_path``: a user's export, serving its own mode (and prob_disp
    when it is an svs or stereo_gt_right graph: the VSN outputs are there)."""

    def __init__(self, model, backend: str, precision: str = "fp32", onnx_path: str | Path | None = None,
                 label: str = "the pipeline's weights") -> None:
        from svs_model.runtime.onnx_export import identity_metadata

        require_runtime(backend)
        self.model, self.backend, self.precision, self.label = model, backend, precision, label
        if precision != "fp32" and backend != "openvino":
            raise SVSError(f"--precision {precision} is not available with --backend {backend} "
                           "(float32 only); use --backend openvino or torch")
        self.expected = identity_metadata(model, "svs", model.cfg.vsn_size_wh)
        self.sessions: dict[str, OnnxSession] = {}
        self.user_file: OnnxSession | None = None
        if onnx_path is not None:
            session = OnnxSession(onnx_path, backend, precision=precision)
            check_identity(session, self.expected, label)
            self.user_file = session
        else:  # the cache is filled by exporting, which needs onnx: say so now, not mid-run
            from svs_model.runtime.onnx_export import require_module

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
        from svs_model.runtime.onnx_export import export_onnx

        path = cache_path(self.expected, mode)
        if path.is_file():
            try:
                session = OnnxSession(path, self.backend, precision=self.precision)
                check_identity(session, self.expected, self.label)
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
        check_identity(session, self.expected, self.label)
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
