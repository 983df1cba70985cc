"""MobileNetV2 encoder and its ImageNet weights read from a TFLite file.

The conversion is proved against the TFLite interpreter running the int8 model itself:
layer by layer on its intermediate tensors (tight: the only difference left is int8
rounding) and end to end on the classifier's logits and top-5 classes. Those tests skip
when ../shared's weights file or ``ai_edge_litert`` is absent; the architecture, padding
and error tests need neither.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from svs_model.errors import SVSError
from svs_model.networks.mobilenet import (
    MOBILENET_TAP_CHANNELS,
    MobileNetV2Classifier,
    MobileNetV2Encoder,
    SameConv2d,
    rgb01_to_mobilenet,
    same_padding,
)
from svs_model.networks.tflite_weights import (
    load_imagenet_encoder,
    read_mobilenet_v2_tflite,
    tflite_layer_tensors,
)

REPO = Path(__file__).resolve().parents[1]
WEIGHTS_DIR = Path(os.environ.get("SVS_MOBILENET_DIR",
                                  REPO.parent / "shared" / "weights" / "mobilenet_v2_imagenet"))
TFLITE = WEIGHTS_DIR / "tf2_mobilenet_v2_1.0_224_ptq.tflite"
REAL = Path(os.environ.get("SVS_REAL_DATA", REPO.parent / "shared" / "data" / "real"))
PHOTOS = {
    "kitti2015": REAL / "kitti2015" / "000000_10" / "image_2.png",
    "kitti2012": REAL / "kitti2012" / "000000_10" / "colored_0.png",
    "middlebury": REAL / "middlebury2014Q" / "Motorcycle" / "im0.png",
}

# End-to-end logit tolerance. The interpreter re-rounds every activation to int8 (53
# layers, 10 residual adds) while the converted model computes in float32 from the same
# dequantised weights, so the logits carry the int8 model's own noise: 0.17-0.75 on the
# images here (logit std ~1.2). A conversion with PyTorch's symmetric padding instead of
# TFLite's bottom/right one gives 1.9-8.3, so 1.0 separates the two.
LOGIT_TOL = 1.0
# Two classes whose float logits are this close may swap places in the int8 model's
# ranking (a swap needs a logit difference below 2 x the noise, and the noise is ~0.3-0.7).
RANK_TIE = 0.5


# --- architecture, no weights needed -------------------------------------------------------


def test_encoder_taps_have_the_documented_strides_and_channels() -> None:
    enc = MobileNetV2Encoder().eval()
    with torch.no_grad():
        taps = enc(torch.zeros(2, 3, 64, 96))
    assert [tuple(t.shape) for t in taps] == [
        (2, c, 64 >> (k + 1), 96 >> (k + 1)) for k, c in enumerate(MOBILENET_TAP_CHANNELS)]
    # Sizes that are not multiples of 32 give ceil-divided maps, as TensorFlow's SAME.
    with torch.no_grad():
        odd = enc(torch.zeros(1, 3, 70, 100))
    assert [tuple(t.shape[-2:]) for t in odd] == [(35, 50), (18, 25), (9, 13), (5, 7), (3, 4)]
    x = torch.rand(1, 3, 8, 8)
    assert torch.equal(rgb01_to_mobilenet(x), x * 2 - 1)
    assert rgb01_to_mobilenet(torch.ones(1)).item() == 1.0
    assert rgb01_to_mobilenet(torch.zeros(1)).item() == -1.0


def test_classifier_has_mobilenet_v2_size() -> None:
    model = MobileNetV2Classifier()
    # MobileNetV2 1.0 with a 1001-way classifier and BatchNorm folded into biases.
    assert sum(p.numel() for p in model.parameters()) == 3_489_097
    assert tuple(model(torch.zeros(1, 3, 64, 64)).shape) == (1, 1001)


def test_same_padding_pads_bottom_right_with_stride_2() -> None:
    assert same_padding(224, 3, 2) == (0, 1)
    assert same_padding(225, 3, 2) == (1, 1)
    assert same_padding(7, 3, 1) == (1, 1)
    assert same_padding(7, 1, 1) == (0, 0)
    conv = SameConv2d(1, 1, 3, stride=2)
    with torch.no_grad():
        conv.weight.fill_(1.0)
        conv.bias.zero_()
        x = torch.arange(16.0).view(1, 1, 4, 4)
        y = conv(x)
    # TensorFlow: output (i, j) sums input rows 2i..2i+2 and columns 2j..2j+2, with the
    # padding row / column after the input only.
    assert tuple(y.shape) == (1, 1, 2, 2)
    assert y[0, 0, 0, 0].item() == x[0, 0, 0:3, 0:3].sum().item()
    assert y[0, 0, 1, 1].item() == x[0, 0, 2:4, 2:4].sum().item()


# --- bad files ------------------------------------------------------------------------------


def _one_add_tflite() -> bytes:
    """A valid TFLite flatbuffer whose graph is a single ADD: a TFLite file of the wrong
    model."""
    import flatbuffers
    import tflite

    b = flatbuffers.Builder(256)

    def int_vector(start, values):
        start(b, len(values))
        for v in reversed(values):
            b.PrependInt32(v)
        return b.EndVector()

    tflite.OperatorCodeStart(b)
    tflite.OperatorCodeAddBuiltinCode(b, tflite.BuiltinOperator.ADD)
    tflite.OperatorCodeAddDeprecatedBuiltinCode(b, tflite.BuiltinOperator.ADD)
    code = tflite.OperatorCodeEnd(b)
    tensors = []
    for _ in range(2):
        shape = int_vector(tflite.TensorStartShapeVector, [1, 4, 4, 3])
        tflite.TensorStart(b)
        tflite.TensorAddShape(b, shape)
        tflite.TensorAddType(b, tflite.TensorType.FLOAT32)
        tensors.append(tflite.TensorEnd(b))
    op_in = int_vector(tflite.OperatorStartInputsVector, [0, 0])
    op_out = int_vector(tflite.OperatorStartOutputsVector, [1])
    tflite.OperatorStart(b)
    tflite.OperatorAddOpcodeIndex(b, 0)
    tflite.OperatorAddInputs(b, op_in)
    tflite.OperatorAddOutputs(b, op_out)
    op = tflite.OperatorEnd(b)
    tflite.SubGraphStartTensorsVector(b, 2)
    for t in reversed(tensors):
        b.PrependUOffsetTRelative(t)
    tensor_vec = b.EndVector()
    tflite.SubGraphStartOperatorsVector(b, 1)
    b.PrependUOffsetTRelative(op)
    op_vec = b.EndVector()
    g_in = int_vector(tflite.SubGraphStartInputsVector, [0])
    g_out = int_vector(tflite.SubGraphStartOutputsVector, [1])
    tflite.SubGraphStart(b)
    tflite.SubGraphAddTensors(b, tensor_vec)
    tflite.SubGraphAddInputs(b, g_in)
    tflite.SubGraphAddOutputs(b, g_out)
    tflite.SubGraphAddOperators(b, op_vec)
    graph = tflite.SubGraphEnd(b)
    tflite.ModelStartOperatorCodesVector(b, 1)
    b.PrependUOffsetTRelative(code)
    codes = b.EndVector()
    tflite.ModelStartSubgraphsVector(b, 1)
    b.PrependUOffsetTRelative(graph)
    graphs = b.EndVector()
    tflite.BufferStart(b)
    buffer = tflite.BufferEnd(b)
    tflite.ModelStartBuffersVector(b, 1)
    b.PrependUOffsetTRelative(buffer)
    buffers = b.EndVector()
    tflite.ModelStart(b)
    tflite.ModelAddVersion(b, 3)
    tflite.ModelAddOperatorCodes(b, codes)
    tflite.ModelAddSubgraphs(b, graphs)
    tflite.ModelAddBuffers(b, buffers)
    b.Finish(tflite.ModelEnd(b), file_identifier=b"TFL3")
    return bytes(b.Output())


def _message(path: Path) -> str:
    with pytest.raises(SVSError) as info:
        read_mobilenet_v2_tflite(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_bad_files_give_one_line_errors_naming_the_path(tmp_path: Path) -> None:
    assert "not found" in _message(tmp_path / "absent.tflite")
    garbage = tmp_path / "garbage.tflite"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, np.uint8).tobytes())
    assert "not a TFLite file" in _message(garbage)
    wrong = tmp_path / "one_add.tflite"
    wrong.write_bytes(_one_add_tflite())
    assert "operator #0 is ADD, expected CONV_2D for encoder.stem" in _message(wrong)
    corrupt = tmp_path / "corrupt.tflite"
    corrupt.write_bytes(b"\x00\x00\x00\x7fTFL3" + bytes(200))
    assert "corrupt or truncated" in _message(corrupt)
    with pytest.raises(SVSError, match="not found"):
        load_imagenet_encoder(MobileNetV2Encoder(), tmp_path / "absent.tflite")


@pytest.mark.skipif(not TFLITE.is_file(), reason=f"{TFLITE} not found")
def test_truncated_file_is_refused(tmp_path: Path) -> None:
    truncated = tmp_path / "half.tflite"
    truncated.write_bytes(TFLITE.read_bytes()[: TFLITE.stat().st_size // 2])
    assert "corrupt or truncated" in _message(truncated)


# --- the conversion against the TFLite interpreter ---------------------------------------


@pytest.fixture(scope="module")
def state() -> dict[str, torch.Tensor]:
    if not TFLITE.is_file():
        pytest.skip(f"{TFLITE} not found")
    return read_mobilenet_v2_tflite(TFLITE)


@pytest.fixture(scope="module")
def classifier(state: dict[str, torch.Tensor]) -> MobileNetV2Classifier:
    model = MobileNetV2Classifier().eval()
    model.load_state_dict(state, strict=True)
    return model


class Int8Model:
    """The quantised model in the TFLite interpreter, intermediate tensors kept."""

    def __init__(self, path: Path) -> None:
        interpreter_mod = pytest.importorskip("ai_edge_litert.interpreter")
        with warnings.catch_warnings():  # "preserve_all_tensors is for debugging": it is
            warnings.simplefilter("ignore", UserWarning)
            self.it = interpreter_mod.Interpreter(
                model_path=str(path), num_threads=1, experimental_preserve_all_tensors=True)
        self.it.allocate_tensors()
        self.details = {d["index"]: d for d in self.it.get_tensor_details()}
        self.input = self.it.get_input_details()[0]

    def run(self, rgb_u8: np.ndarray) -> torch.Tensor:
        """(224, 224, 3) uint8 RGB -> the float input the int8 model sees, (1, 3, 224, 224)."""
        self.it.set_tensor(self.input["index"], rgb_u8[None])
        self.it.invoke()
        scale, zero = self.input["quantization"]
        return torch.from_numpy((rgb_u8.astype(np.float32) - zero) * scale).permute(2, 0, 1)[None]

    def tensor(self, idx: int) -> tuple[torch.Tensor, float, float, float]:
        """Dequantised tensor ``idx`` (NCHW when 4-D), its scale and representable range."""
        scale, zero = self.details[idx]["quantization"]
        q = self.it.get_tensor(idx).astype(np.float32)
        x = torch.from_numpy((q - zero) * scale)
        if x.ndim == 4:
            x = x.permute(0, 3, 1, 2)
        return x, scale, (-128 - zero) * scale, (127 - zero) * scale


@pytest.fixture(scope="module")
def layers(state: dict[str, torch.Tensor]) -> dict[str, tuple[int, int]]:
    return tflite_layer_tensors(TFLITE)


@pytest.fixture(scope="module")
def int8_model(state: dict[str, torch.Tensor]) -> Int8Model:
    return Int8Model(TFLITE)


def _photo_224(name: str) -> np.ndarray:
    """Centre square crop of a real photo (or a synthetic pattern) at 224x224, uint8 RGB."""
    if name == "synthetic":
        yy, xx = np.mgrid[0:224, 0:224]
        checker = ((xx // 28 + yy // 28) % 2) * 255
        return np.stack([xx * 255 // 223, yy * 255 // 223, checker], -1).astype(np.uint8)
    path = PHOTOS[name]
    if not path.is_file():
        pytest.skip(f"{path} not found")
    img = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    h, w = img.shape[:2]
    s = min(h, w)
    crop = img[(h - s) // 2:(h - s) // 2 + s, (w - s) // 2:(w - s) // 2 + s]
    return cv2.resize(crop, (224, 224), interpolation=cv2.INTER_AREA)


@pytest.mark.parametrize("image", ["kitti2015", "synthetic"])
def test_every_layer_matches_the_interpreter(image: str, classifier: MobileNetV2Classifier,
                                             int8_model: Int8Model,
                                             layers: dict[str, tuple[int, int]]) -> None:
    """Feed each converted layer the interpreter's own (dequantised) input of that layer and
    compare with the interpreter's output, in units of that output's int8 step. One conv +
    requantisation can only differ by the final rounding (0.5 step); a block re-rounds up to
    three times inside (expand, depthwise, add), measured <= 2 steps. A wrong layout, scale
    or padding is off by tens to hundreds of steps (symmetric padding: 95-255)."""
    int8_model.run(_photo_224(image))
    assert len(layers) == 20  # stem, 17 blocks, head, classifier
    for name, (src, dst) in layers.items():
        x = int8_model.tensor(src)[0]
        want, step, low, high = int8_model.tensor(dst)
        with torch.no_grad():
            got = classifier.get_submodule(name)(x)
            if name in ("encoder.stem", "head"):
                got = F.relu6(got)
        err = (got.reshape(want.shape).clamp(low, high) - want).abs() / step
        single = name in ("encoder.stem", "head", "classifier")
        assert err.max().item() <= (0.51 if single else 3.0), name
        assert err.mean().item() <= (0.3 if single else 0.5), name


@pytest.mark.parametrize("image", ["kitti2015", "kitti2012", "middlebury", "synthetic"])
def test_float_classifier_agrees_with_the_int8_interpreter(
        image: str, classifier: MobileNetV2Classifier, int8_model: Int8Model,
        layers: dict[str, tuple[int, int]]) -> None:
    x = int8_model.run(_photo_224(image))
    int8_logits = int8_model.tensor(layers["classifier"][1])[0].reshape(-1).double()
    with torch.no_grad():
        logits = classifier(x)[0].double()
    assert (logits - int8_logits).abs().max().item() <= LOGIT_TOL
    top5 = logits.topk(5).indices.tolist()
    int8_top5 = int8_logits.topk(5).indices.tolist()
    assert top5[0] == int8_top5[0]
    # The top-5 sets may differ only by classes tied with the 5th within RANK_TIE.
    fifth = logits[top5[4]].item()
    for c in set(top5) ^ set(int8_top5):
        assert abs(logits[c].item() - fifth) <= RANK_TIE, (top5, int8_top5)
    if image == "middlebury":  # the Motorcycle scene: ImageNet's own classes for it
        labels = (WEIGHTS_DIR / "imagenet_labels.txt").read_text().splitlines()
        assert labels[top5[0]] in ("moped", "motor scooter, scooter")


def test_load_imagenet_encoder_gives_the_classifier_features(
        state: dict[str, torch.Tensor], classifier: MobileNetV2Classifier) -> None:
    enc = MobileNetV2Encoder().eval()
    load_imagenet_encoder(enc, TFLITE)
    assert torch.equal(enc.blocks[16].project.weight, state["encoder.blocks.16.project.weight"])
    x = rgb01_to_mobilenet(torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(0)))
    with torch.no_grad():
        for a, b in zip(enc(x), classifier.encoder(x), strict=True):
            assert torch.equal(a, b)
