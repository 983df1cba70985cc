"""Read MobileNetV2 ImageNet weights from a TensorFlow Lite file into float tensors.

The file is parsed with the ``tflite`` package (the flatbuffer schema, pure Python). Layers
are matched to the PyTorch model by walking the graph's operators in execution order and
following the data flow (each convolution must consume the previous layer's output, each
residual ADD the block's input), so a file of another architecture is refused instead of
being loaded by luck. Quantised tensors are dequantised:

- int8 weights, one scale per output channel: w = scale[c] * (q - zero_point[c]);
- int32 biases: b = q * input_scale * weight_scale[c] (TFLite's bias convention);
- layouts: convolution OHWI -> OIHW, depthwise 1HWC -> C1HW, fully connected (O, I) ->
  (O, I, 1, 1). Float32 tensors (a float TFLite file) are taken as they are.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from svs_model.errors import SVSError
from svs_model.networks.mobilenet import MobileNetV2Classifier, MobileNetV2Encoder, SameConv2d

TFLITE_IDENTIFIER = b"TFL3"
# Operators that only change the number format or the shape of the running tensor.
_TRANSPARENT = {"QUANTIZE", "DEQUANTIZE"}
_TAIL = {"RESHAPE", "SOFTMAX", "QUANTIZE", "DEQUANTIZE"}


class _FileError(Exception):
    """A problem in the file; turned into an SVSError naming the path."""


@dataclass(frozen=True)
class _Step:
    """One operator the MobileNetV2 graph must contain, in execution order."""

    kind: str  # "conv", "depthwise", "add", "mean" or "classifier"
    name: str = ""  # module name in MobileNetV2Classifier, for convolutions
    module: SameConv2d | None = None
    relu6: bool = False
    block_start: bool = False  # this step's input is the input of a residual block


def _expected_steps(model: MobileNetV2Classifier) -> list[_Step]:
    """The operator sequence of MobileNetV2Classifier, in TFLite's execution order."""
    enc = model.encoder
    steps = [_Step("conv", "encoder.stem", enc.stem, relu6=True)]
    for i, block in enumerate(enc.blocks):
        prefix = f"encoder.blocks.{i}"
        first = True
        if block.expand is not None:
            steps.append(_Step("conv", f"{prefix}.expand", block.expand, True, first))
            first = False
        steps.append(_Step("depthwise", f"{prefix}.depthwise", block.depthwise, True, first))
        steps.append(_Step("conv", f"{prefix}.project", block.project, False))
        if block.residual:
            steps.append(_Step("add", prefix))
    steps.append(_Step("conv", "head", model.head, relu6=True))
    steps.append(_Step("mean", "pool"))
    steps.append(_Step("classifier", "classifier", model.classifier, relu6=False))
    return steps


class _Graph:
    """Typed access to subgraph 0 of a parsed TFLite model."""

    def __init__(self, data: bytes) -> None:
        import tflite  # runtime dependency; imported here so the encoder needs no tflite

        self.tfl = tflite
        self.data = data
        self.model = tflite.Model.GetRootAs(data, 0)
        if self.model.SubgraphsLength() != 1:
            raise _FileError(f"expected 1 subgraph, found {self.model.SubgraphsLength()}")
        self.graph = self.model.Subgraphs(0)
        codes = {v: k for k, v in vars(tflite.BuiltinOperator).items() if not k.startswith("_")}
        self.op_names = []
        for i in range(self.graph.OperatorsLength()):
            oc = self.model.OperatorCodes(self.graph.Operators(i).OpcodeIndex())
            # Files from before schema v3a keep the code in deprecated_builtin_code only.
            code = max(oc.BuiltinCode(), oc.DeprecatedBuiltinCode())
            self.op_names.append(codes.get(code, f"op{code}"))
        self._np_types = {
            tflite.TensorType.FLOAT32: np.float32,
            tflite.TensorType.INT8: np.int8,
            tflite.TensorType.UINT8: np.uint8,
            tflite.TensorType.INT32: np.int32,
        }

    def tensor_name(self, idx: int) -> str:
        return self.graph.Tensors(idx).Name().decode(errors="replace")

    def scales(self, idx: int) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(scale, zero_point, quantized_dimension) of tensor ``idx``, None if unquantised."""
        q = self.graph.Tensors(idx).Quantization()
        if q is None or q.ScaleLength() == 0:
            return None
        zp = q.ZeroPointAsNumpy() if q.ZeroPointLength() else np.zeros(q.ScaleLength(), np.int64)
        return q.ScaleAsNumpy().astype(np.float64), np.asarray(zp, np.int64), q.QuantizedDimension()

    def array(self, idx: int) -> np.ndarray:
        """The constant data of tensor ``idx`` in its stored type and shape."""
        t = self.graph.Tensors(idx)
        name = self.tensor_name(idx)
        dtype = self._np_types.get(t.Type())
        if dtype is None:
            raise _FileError(f"tensor {name!r} has unsupported type {t.Type()}")
        shape = tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else ()
        buf = self.model.Buffers(t.Buffer())
        if buf.DataLength():
            raw = buf.DataAsNumpy().tobytes()
        elif buf.Offset() > 1:  # large models keep buffers after the flatbuffer
            raw = self.data[buf.Offset(): buf.Offset() + buf.Size()]
        else:
            raise _FileError(f"tensor {name!r} has no constant data")
        want = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        if len(raw) != want:
            raise _FileError(f"tensor {name!r} holds {len(raw)} bytes, expected {want} for "
                             f"shape {shape}")
        return np.frombuffer(raw, dtype).reshape(shape)

    def options(self, op_index: int, cls: type) -> object:
        table = self.graph.Operators(op_index).BuiltinOptions()
        if table is None:
            raise _FileError(f"operator #{op_index} has no options")
        opts = cls()
        opts.Init(table.Bytes, table.Pos)
        return opts


def _dequantised_weight(g: _Graph, idx: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Float64 weight in its stored layout, and its per-output-channel scales (None when
    stored as float). Per-channel scales run along the quantised dimension."""
    q = g.array(idx)
    if q.dtype == np.float32:
        return q.astype(np.float64), None
    params = g.scales(idx)
    if params is None:
        raise _FileError(f"tensor {g.tensor_name(idx)!r} is {q.dtype} without quantisation")
    scale, zero, axis = params
    shape = [1] * q.ndim
    if scale.size > 1:
        shape[axis] = scale.size
    w = (q.astype(np.float64) - zero.reshape(shape)) * scale.reshape(shape)
    return w, scale


def _dequantised_bias(g: _Graph, idx: int, input_idx: int, w_scale: np.ndarray | None,
                      channels: int) -> np.ndarray:
    """Float64 bias (channels,); int32 biases are in units of input_scale * w_scale[c]."""
    q = g.array(idx)
    if q.dtype == np.float32:
        return q.astype(np.float64)
    in_params = g.scales(input_idx)
    if q.dtype != np.int32 or in_params is None or w_scale is None:
        raise _FileError(f"bias {g.tensor_name(idx)!r}: cannot dequantise a {q.dtype} bias of a "
                         f"layer without quantised input and weights")
    scale = in_params[0][0] * np.broadcast_to(w_scale, (channels,))
    return q.astype(np.float64) * scale


def _check_options(g: _Graph, k: int, step: _Step) -> None:
    """Stride, padding, dilation and fused activation of operator ``k`` against ``step``."""
    tfl = g.tfl
    conv = step.module
    assert conv is not None
    if step.kind == "classifier" and g.op_names[k] == "FULLY_CONNECTED":
        act = g.options(k, tfl.FullyConnectedOptions).FusedActivationFunction()
    else:
        cls = tfl.DepthwiseConv2DOptions if step.kind == "depthwise" else tfl.Conv2DOptions
        opts = g.options(k, cls)
        stride = (opts.StrideH(), opts.StrideW())
        if stride != tuple(conv.stride):
            raise _FileError(f"{step.name}: stride {stride}, expected {tuple(conv.stride)}")
        if (opts.DilationHFactor(), opts.DilationWFactor()) != (1, 1):
            raise _FileError(f"{step.name}: dilated convolution, expected dilation 1")
        if conv.kernel_size != (1, 1) and opts.Padding() != tfl.Padding.SAME:
            raise _FileError(f"{step.name}: padding is not SAME")
        if step.kind == "depthwise" and opts.DepthMultiplier() not in (0, 1):
            raise _FileError(f"{step.name}: depth multiplier {opts.DepthMultiplier()}, expected 1")
        act = opts.FusedActivationFunction()
    want = tfl.ActivationFunctionType.RELU6 if step.relu6 else tfl.ActivationFunctionType.NONE
    if act != want:
        raise _FileError(f"{step.name}: fused activation {act}, expected "
                         f"{'RELU6' if step.relu6 else 'NONE'}")


def _layer_tensors(g: _Graph, k: int, step: _Step) -> tuple[torch.Tensor, torch.Tensor]:
    """Float32 (weight OIHW, bias) of convolution operator ``k``."""
    conv = step.module
    assert conv is not None
    inputs = g.graph.Operators(k).InputsAsNumpy()
    if len(inputs) < 3 or inputs[2] < 0:
        raise _FileError(f"{step.name}: operator #{k} has no bias")
    w, w_scale = _dequantised_weight(g, int(inputs[1]))
    if step.kind == "depthwise":
        w = w.transpose(3, 0, 1, 2) if w.ndim == 4 else w  # 1HWC -> C1HW
    elif w.ndim == 2:
        w = w[:, :, None, None]  # fully connected (O, I) -> (O, I, 1, 1)
    else:
        w = w.transpose(0, 3, 1, 2)  # OHWI -> OIHW
    if tuple(w.shape) != tuple(conv.weight.shape):
        raise _FileError(f"{step.name}: weight {g.tensor_name(int(inputs[1]))!r} has shape "
                         f"{tuple(w.shape)} after layout conversion, expected "
                         f"{tuple(conv.weight.shape)}")
    b = _dequantised_bias(g, int(inputs[2]), int(inputs[0]), w_scale, w.shape[0])
    if tuple(b.shape) != tuple(conv.bias.shape):
        raise _FileError(f"{step.name}: bias has shape {tuple(b.shape)}, expected "
                         f"{tuple(conv.bias.shape)}")
    return (torch.from_numpy(np.ascontiguousarray(w, np.float32)),
            torch.from_numpy(np.ascontiguousarray(b, np.float32)))


_OP_FOR_KIND = {
    "conv": {"CONV_2D"},
    "depthwise": {"DEPTHWISE_CONV_2D"},
    "add": {"ADD"},
    "mean": {"MEAN", "AVERAGE_POOL_2D"},
    "classifier": {"CONV_2D", "FULLY_CONNECTED"},
}


def _walk(g: _Graph, steps: list[_Step]) -> tuple[dict[str, torch.Tensor], dict[str, tuple[int, int]]]:
    """Match the graph's operators to ``steps`` along the data flow.

    Returns the state dict, and for the stem, each block, the head and the classifier the
    TFLite (input, output) tensor indices (see ``tflite_layer_tensors``).
    """
    if g.graph.InputsLength() != 1:
        raise _FileError(f"expected 1 graph input, found {g.graph.InputsLength()}")
    current = int(g.graph.Inputs(0))  # the tensor the next layer must consume
    block_input = current
    state: dict[str, torch.Tensor] = {}
    io: dict[str, tuple[int, int]] = {}
    s = 0
    for k, op_name in enumerate(g.op_names):
        op = g.graph.Operators(k)
        inputs = [int(i) for i in op.InputsAsNumpy()] if op.InputsLength() else []
        outputs = [int(i) for i in op.OutputsAsNumpy()] if op.OutputsLength() else []
        if s == len(steps):
            if op_name not in _TAIL or not inputs or inputs[0] != current:
                raise _FileError(f"unexpected operator #{k} {op_name} after the classifier")
            current = outputs[0]
            continue
        if op_name in _TRANSPARENT and inputs and inputs[0] == current:
            current = outputs[0]
            continue
        step = steps[s]
        if op_name not in _OP_FOR_KIND[step.kind]:
            raise _FileError(f"operator #{k} is {op_name}, expected "
                             f"{'/'.join(sorted(_OP_FOR_KIND[step.kind]))} for {step.name} "
                             f"(not a MobileNetV2 1.0 graph)")
        if step.block_start:
            block_input = current
        if step.kind == "add":
            if sorted(inputs) != sorted([current, block_input]):
                raise _FileError(f"{step.name}: residual ADD (operator #{k}) does not add the "
                                 f"block's input to its projection")
        elif not inputs or inputs[0] != current:
            raise _FileError(f"operator #{k} ({op_name}, {step.name}) does not consume the "
                             f"previous layer's output")
        if step.module is not None:
            _check_options(g, k, step)
            w, b = _layer_tensors(g, k, step)
            state[f"{step.name}.weight"], state[f"{step.name}.bias"] = w, b
        if len(outputs) != 1:
            raise _FileError(f"operator #{k} ({op_name}) has {len(outputs)} outputs, expected 1")
        if step.name in ("encoder.stem", "head", "classifier"):
            io[step.name] = (current, outputs[0])
        current = outputs[0]
        s += 1
        block = _block_name(step.name)
        if block and (s == len(steps) or _block_name(steps[s].name) != block):
            io[block] = (block_input, current)  # the block's last step just ran
    if s < len(steps):
        raise _FileError(f"graph ends after {s} of the {len(steps)} MobileNetV2 layers "
                         f"(missing {steps[s].name})")
    return state, io


def _block_name(step_name: str) -> str:
    """``encoder.blocks.3`` for the steps of block 3, "" for other steps."""
    parts = step_name.split(".")
    return ".".join(parts[:3]) if parts[:2] == ["encoder", "blocks"] else ""


def _read(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, tuple[int, int]]]:
    """``_walk`` on the file at ``path``, every failure as an SVSError naming the path."""
    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: MobileNetV2 TFLite weights file not found")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SVSError(f"{path}: cannot read ({e.strerror or e})") from None
    if len(data) < 8 or data[4:8] != TFLITE_IDENTIFIER:
        raise SVSError(f"{path}: not a TFLite file (no {TFLITE_IDENTIFIER.decode()!r} identifier)")
    with torch.device("meta"):  # shapes only, no allocation
        reference = MobileNetV2Classifier()
    try:
        return _walk(_Graph(data), _expected_steps(reference))
    except _FileError as e:
        raise SVSError(f"{path}: {e}") from None
    except Exception as e:  # truncated or corrupt flatbuffers fail deep inside the parser
        raise SVSError(f"{path}: corrupt or truncated TFLite file ({type(e).__name__}: {e})") from None


def read_mobilenet_v2_tflite(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Float32 state dict of ``MobileNetV2Classifier`` from a MobileNetV2 1.0 TFLite file
    (int8 post-training-quantised or float).

    Keys ``encoder.stem.*``, ``encoder.blocks.{i}.{expand,depthwise,project}.*``,
    ``head.*``, ``classifier.*`` (weight OIHW, bias (C,)). Raises SVSError naming the path
    when the file is missing, truncated, not TFLite, or not this architecture.
    """
    return _read(path)[0]


def tflite_layer_tensors(path: str | os.PathLike) -> dict[str, tuple[int, int]]:
    """TFLite tensor indices (input, output) of ``encoder.stem`` (conv + ReLU6),
    ``encoder.blocks.{i}`` (a whole inverted residual, ADD included), ``head`` (conv +
    ReLU6) and ``classifier`` (its input is the pooled head), found by the same graph walk
    as the weights: for checking the conversion layer by layer against a TFLite
    interpreter's intermediate tensors."""
    return _read(path)[1]


def load_imagenet_encoder(encoder: MobileNetV2Encoder, path: str | os.PathLike) -> None:
    """Copy the ImageNet weights of the TFLite file at ``path`` into ``encoder`` (its
    parameters keep their device and dtype). Raises SVSError as ``read_mobilenet_v2_tflite``."""
    prefix = "encoder."
    wanted = encoder.state_dict().keys()  # a truncated encoder (num_blocks) takes its prefix
    state = {k[len(prefix):]: v for k, v in read_mobilenet_v2_tflite(path).items()
             if k.startswith(prefix) and k[len(prefix):] in wanted}
    encoder.load_state_dict(state, strict=True)
