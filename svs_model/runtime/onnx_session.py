"""One exported .onnx file opened in ONNX Runtime or OpenVINO for the CPU: ``OnnxSession``.

The lowest layer of ``svs_model.runtime``: ``onnx_export`` verifies its graphs with it and
``backends`` serves the pipeline's networks through it.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_model.runtime import BACKENDS, INSTALL_HINT, check_backend_precision

RUNTIMES = tuple(b for b in BACKENDS if b != "torch")  # the ONNX runtimes
OV_PRECISION = {"fp32": "f32", "bf16": "bf16"}  # svs_model.runtime.PRECISIONS -> OpenVINO's names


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
        check_backend_precision(backend, precision)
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
