"""Fast inference: ONNX export of the whole SVSNet, ONNX Runtime / OpenVINO backends."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from svs_model.checkpoint import SHIPPED_DIR, load_checkpoint, save_checkpoint
from svs_model.cli.main import app
from svs_model.config import DEFAULT_CHECKPOINT, SYNTH_CHECKPOINT, VSNConfig, get_preset
from svs_model.errors import SVSError
from svs_model.io_utils import load_npy, write_image_rgb
from svs_model.networks import SVSNet
from svs_model.networks.vsn import channel_softmax_export_form
from svs_model.ops import correlation1d, primitive_disparity, selection
from svs_model.ops.correlation import correlation1d_export_form
from svs_model.ops.selection import primitive_disparity_export_form, selection_export_form
from svs_model.pipeline import load_pipeline

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
# OpenVINO is a second, optional runtime: without it only its own tests skip, the ONNX
# Runtime ones still run.
try:
    import openvino  # noqa: F401

    HAS_OPENVINO = True
except ImportError:
    HAS_OPENVINO = False
needs_openvino = pytest.mark.skipif(not HAS_OPENVINO, reason="openvino not installed (svs[openvino])")
RUNTIMES = ["onnxruntime", pytest.param("openvino", marks=needs_openvino)]
AVAILABLE_RUNTIMES = ("onnxruntime", "openvino") if HAS_OPENVINO else ("onnxruntime",)

from svs_model.runtime import backends  # noqa: E402
from svs_model.runtime.onnx_export import export_onnx, weights_digest  # noqa: E402

SVS = Path(sys.executable).parent / "svs"
TINY = SYNTH_CHECKPOINT  # the shipped tiny-preset pipeline

needs_shipped = pytest.mark.skipif(not (SHIPPED_DIR / TINY / "config.json").is_file(),
                                   reason="no shipped tiny-e2e checkpoint")


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    """The tests export into one temporary cache, never the user's ~/.cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SVS_CACHE_DIR", str(tmp_path_factory.mktemp("onnx-cache")))
        yield


@pytest.fixture(scope="module")
def pipes() -> dict:
    """The shipped tiny pipeline in each backend (the two ONNX ones share one export)."""
    if not (SHIPPED_DIR / TINY / "config.json").is_file():
        pytest.skip("no shipped tiny-e2e checkpoint")
    return {backend: load_pipeline(TINY, backend=backend) for backend in ("torch", *AVAILABLE_RUNTIMES)}


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    from svs_model.synth.scene import render_scene

    return render_scene(9_000_123, 640, 192).left


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """The shipped tiny checkpoint exported at its own size, svs mode."""
    if not (SHIPPED_DIR / TINY / "config.json").is_file():
        pytest.skip("no shipped tiny-e2e checkpoint")
    model, _ = load_checkpoint(TINY)
    path = tmp_path_factory.mktemp("export") / "tiny.onnx"
    report = export_onnx(model, path, mode="svs", checkpoint=TINY)
    assert report.checked_with == "onnxruntime"
    return path


# ------------------------------------------------------------------ the ONNX forms of the ops


@pytest.mark.parametrize("padding", ["zeros", "border"])
@pytest.mark.parametrize("num_disp,width", [(1, 7), (5, 9), (12, 8)])
def test_selection_export_form_equals_the_op(padding, num_disp, width):
    gen = torch.Generator().manual_seed(num_disp)
    prob = torch.softmax(torch.randn(2, num_disp, 4, width, generator=gen, dtype=torch.float64), 1)
    image = torch.randn(2, 3, 4, width, generator=gen, dtype=torch.float64) * 100
    torch.testing.assert_close(selection_export_form(prob, image, padding), selection(prob, image, padding),
                               rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("symmetric", [True, False])
@pytest.mark.parametrize("max_disp,width", [(3, 11), (6, 40), (9, 5)])
def test_correlation_export_form_equals_the_op(symmetric, max_disp, width):
    gen = torch.Generator().manual_seed(max_disp)
    left = torch.randn(2, 5, 3, width, generator=gen, dtype=torch.float64)
    right = torch.randn(2, 5, 3, width, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(correlation1d_export_form(left, right, max_disp, symmetric),
                               correlation1d(left, right, max_disp, symmetric), rtol=1e-12, atol=1e-12)
    # float32 at the tiny preset's size: the same to rounding
    left, right = (torch.randn(1, 16, 48, 160, generator=gen) for _ in range(2))
    torch.testing.assert_close(correlation1d_export_form(left, right, 20, symmetric),
                               correlation1d(left, right, 20, symmetric), rtol=1e-5, atol=1e-6)


def test_primitive_disparity_export_form_equals_the_op():
    prob = torch.softmax(torch.randn(2, 13, 4, 6, dtype=torch.float64), 1)
    torch.testing.assert_close(primitive_disparity_export_form(prob), primitive_disparity(prob),
                               rtol=1e-12, atol=1e-12)


def test_channel_softmax_export_form_equals_softmax():
    logits = torch.randn(2, 9, 4, 5, dtype=torch.float64) * 40  # spreads that overflow a naive exp
    torch.testing.assert_close(channel_softmax_export_form(logits), torch.softmax(logits, 1),
                               rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------------ the exported file


@needs_shipped
def test_export_is_one_checked_graph_of_standard_operators(exported):
    proto = onnx.load(str(exported))
    onnx.checker.check_model(proto, full_check=True)
    assert {op.domain for op in proto.graph.node} <= {"", "ai.onnx"}  # no custom ops
    assert [i.name for i in proto.graph.input] == ["left_vsn", "left_smn"]
    outputs = [o.name for o in proto.graph.output]
    assert outputs[:4] == ["prob_volume", "right_view", "prob_disparity", "disparity"]
    assert outputs[4:] == [f"pyramid_{i}" for i in range(7)]
    meta = {p.key: p.value for p in proto.metadata_props}
    model, _ = load_checkpoint(TINY)
    assert meta["svs.preset"] == "tiny" and meta["svs.mode"] == "svs"
    assert meta["svs.vsn_size"] == "320x96" and meta["svs.smn_size"] == "640x192"
    assert meta["svs.weights_sha256"] == weights_digest(model)
    assert meta["svs.checkpoint"] == TINY


@needs_shipped
@pytest.mark.parametrize("backend", RUNTIMES)
def test_backends_match_pytorch_fp32_on_a_synth_frame(backend, frame, pipes):
    ref, fast = pipes["torch"], pipes[backend]
    assert fast.backend == backend and fast.runner is not None
    a, b = ref.predict(frame), fast.predict(frame)
    mean = float(a.disparity_px.mean())
    assert mean > 2.0  # a trained model, not a constant
    assert np.abs(a.disparity_px - b.disparity_px).mean() < 0.005 * mean
    assert np.abs(a.disparity_px - b.disparity_px).max() < 0.01 * mean
    np.testing.assert_allclose(b.prob_volume, a.prob_volume, atol=1e-4)
    np.testing.assert_allclose(b.prob_disparity, a.prob_disparity, atol=2e-3)
    assert np.abs(a.right_view.astype(int) - b.right_view.astype(int)).max() <= 1
    assert len(b.pyramid) == len(a.pyramid) == 7
    for la, lb in zip(a.pyramid, b.pyramid, strict=True):
        assert la.shape == lb.shape
        assert np.abs(la - lb).max() < 1e-3 * max(1.0, float(np.abs(la).max()))
    assert b.camera_source == "assumed" and b.mode == "svs" and b.net_size_wh == (320, 96)  # no camera: the default
    flipped = np.ascontiguousarray(frame[:, ::-1])
    pair = fast.predict_batch([frame, flipped])  # OpenVINO compiles a second, batch-2 model
    np.testing.assert_allclose(pair[0].disparity_px, b.disparity_px, atol=1e-4)
    np.testing.assert_allclose(pair[1].disparity_px, fast.predict(flipped).disparity_px, atol=1e-4)


@pytest.mark.slow  # two more exports
@needs_shipped
def test_other_modes_and_batches_through_onnxruntime(frame, pipes):
    ref, fast = pipes["torch"], pipes["onnxruntime"]
    right = np.ascontiguousarray(np.roll(frame, -6, axis=1))
    for mode in ("stereo_gt_right", "prob_disp"):
        a = ref.predict(frame, right=right, mode=mode)
        b = fast.predict(frame, right=right, mode=mode)
        assert np.abs(a.disparity_px - b.disparity_px).max() < 1e-3 * max(1.0, float(a.disparity_px.max()))
        assert len(a.pyramid) == len(b.pyramid)
    flipped = np.ascontiguousarray(frame[:, ::-1])
    batch = fast.predict_batch([frame, flipped])
    for im, p in zip([frame, flipped], batch, strict=True):
        np.testing.assert_allclose(p.disparity_px, fast.predict(im).disparity_px, atol=1e-4)
    digest = fast.runner.expected["weights_sha256"][:20]
    assert sorted(p.name.split("-")[1] for p in backends.cache_dir().glob(f"tiny-*-{digest}-*.onnx")) == \
        ["prob_disp", "stereo_gt_right", "svs"]


@needs_shipped
@needs_openvino
def test_user_file_is_run_and_must_match_the_checkpoint(exported, frame, pipes):
    pipe = load_pipeline(TINY, backend="openvino", onnx_path=str(exported))  # the exported weights
    assert pipe.runner.user_file is not None
    ref = pipes["torch"].predict(frame)
    assert np.abs(pipe.predict(frame).disparity_px - ref.disparity_px).mean() < 0.005 * ref.disparity_px.mean()
    with pytest.raises(SVSError, match="mode stereo_gt_right needs `svs export-onnx --mode stereo_gt_right`"):
        pipe.predict(frame, right=frame, mode="stereo_gt_right")
    # other weights of the same preset
    with pytest.raises(SVSError, match=r"weights \(sha256\)"):
        load_pipeline("tiny-smn", backend="onnxruntime", onnx_path=str(exported))
    with pytest.raises(SVSError, match="--onnx needs --backend"):
        load_pipeline(TINY, onnx_path=str(exported))


def _with_metadata(src: Path, dst: Path, **changes: str) -> Path:
    proto = onnx.load(str(src))
    for prop in proto.metadata_props:
        key = prop.key.removeprefix("svs.")
        if key in changes:
            prop.value = changes[key]
    onnx.save(proto, str(dst))
    return dst


@pytest.fixture(scope="module")
def bigger(tmp_path_factory) -> Path:
    """The shipped tiny VSN exported at twice its size."""
    if not (SHIPPED_DIR / TINY / "config.json").is_file():
        pytest.skip("no shipped tiny-e2e checkpoint")
    model, _ = load_checkpoint(TINY)
    path = tmp_path_factory.mktemp("bigger") / "big.onnx"
    return export_onnx(model, path, mode="prob_disp", size_wh=(640, 192), verify=False).path


@needs_shipped
@pytest.mark.parametrize("backend", RUNTIMES)
def test_mismatched_and_corrupt_files_are_refused(exported, bigger, tmp_path, backend):
    other_preset = _with_metadata(exported, tmp_path / "paper.onnx", preset="paper")
    with pytest.raises(SVSError, match=f"exported with preset paper .* but checkpoint {TINY} has tiny"):
        load_pipeline(TINY, backend=backend, onnx_path=str(other_preset))
    with pytest.raises(SVSError, match="exported with VSN input size 640x192 .* has 320x96"):
        load_pipeline(TINY, backend=backend, onnx_path=str(bigger))
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(exported.read_bytes()[: 5000])
    with pytest.raises(SVSError, match="corrupt.onnx: not a valid ONNX model"):
        load_pipeline(TINY, backend=backend, onnx_path=str(corrupt))
    foreign = tmp_path / "foreign.onnx"
    graph = onnx.helper.make_graph([onnx.helper.make_node("Relu", ["x"], ["y"])], "g",
                                   [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])],
                                   [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])])
    onnx.save(onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)]), str(foreign))
    with pytest.raises(SVSError, match="not an SVS export"):
        load_pipeline(TINY, backend=backend, onnx_path=str(foreign))


@needs_shipped
def test_cache_is_reused_and_a_damaged_entry_rebuilt(frame, capsys, pipes):
    pipes["onnxruntime"].predict(frame)  # sessions open (and export) on first use
    digest = pipes["onnxruntime"].runner.expected["weights_sha256"][:20]
    (path,) = backends.cache_dir().glob(f"tiny-svs-320x96-{digest}-*.onnx")
    stamp = path.stat().st_mtime_ns
    load_pipeline(TINY, backend="onnxruntime").predict(frame)
    assert path.stat().st_mtime_ns == stamp  # not exported again
    path.write_bytes(b"not a protobuf")
    pred = load_pipeline(TINY, backend="onnxruntime").predict(frame)
    err = capsys.readouterr().err
    assert "re-exporting the cached graph" in err and "exporting the networks (svs) to ONNX once" in err
    assert path.stat().st_size > 100_000 and pred.disparity_px.mean() > 2.0
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temp file left


def test_a_cache_entry_of_another_mode_is_rebuilt_not_run(frame, capsys, pipes):
    """The cache identity includes the mode, checked on load: a prob_disp graph under the svs
    graph's name (a copied or renamed entry) is re-exported, never run as the svs graph
    (today's KeyError 'disparity')."""
    want = pipes["onnxruntime"].predict(frame).disparity_px
    runner = pipes["onnxruntime"].runner
    svs_path = backends.cache_path(runner.expected, "svs")
    prob_path = backends.cache_path(runner.expected, "prob_disp")
    pipes["onnxruntime"].predict(frame, mode="prob_disp")  # the prob_disp graph is cached too
    svs_path.write_bytes(prob_path.read_bytes())
    capsys.readouterr()
    pred = load_pipeline(TINY, backend="onnxruntime").predict(frame)
    err = capsys.readouterr().err
    assert "a graph of mode prob_disp, expected mode svs" in err and "exporting the networks (svs)" in err
    np.testing.assert_allclose(pred.disparity_px, want, atol=1e-4)
    session = backends.OnnxSession(svs_path, "onnxruntime")
    assert session.metadata["mode"] == "svs"
    with pytest.raises(SVSError, match="expected mode prob_disp"):
        backends.check_identity(session, runner.expected, "tiny", mode="prob_disp")


def test_export_refuses_sizes_the_networks_cannot_take(tmp_path):
    model = SVSNet(get_preset("tiny"))
    for size, message in [((100, 96), "multiple of 32"), ((0, 96), "multiple of 32")]:
        with pytest.raises(SVSError, match=message):
            export_onnx(model, tmp_path / "x.onnx", size_wh=size)
    fc = replace(get_preset("tiny"), vsn=VSNConfig(width=64, height=32, num_disparities=5,
                                                     vgg_channels=(4, 4, 4, 4, 4), branch_channels=4,
                                                     top="fc", fc_channels=8))
    with pytest.raises(SVSError, match="fc top is tied to 64x32"):
        export_onnx(SVSNet(fc), tmp_path / "x.onnx", size_wh=(128, 64))
    with pytest.raises(SVSError, match="mode must be one of"):
        export_onnx(model, tmp_path / "x.onnx", mode="stereo")
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_a_missing_runtime_is_one_clear_error(monkeypatch):
    import onnxruntime

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import now raises ImportError
    with pytest.raises(SVSError, match=r"--backend onnxruntime needs the onnxruntime package.*svs\[onnx\]"):
        load_pipeline(TINY, backend="onnxruntime")
    monkeypatch.setitem(sys.modules, "openvino", None)
    with pytest.raises(SVSError, match=r"svs\[openvino\]"):
        load_pipeline(TINY, backend="openvino")
    monkeypatch.setitem(sys.modules, "onnx", None)
    with pytest.raises(SVSError, match=r"ONNX export needs the onnx package.*svs\[onnx\]"):
        export_onnx(SVSNet(get_preset("tiny")), Path("unused.onnx"))
    monkeypatch.setitem(sys.modules, "onnxruntime", onnxruntime)
    with pytest.raises(SVSError, match=r"--backend onnxruntime needs the onnx package"):
        load_pipeline(TINY, backend="onnxruntime")  # the cache is filled by exporting


@needs_shipped
def test_an_unwritable_cache_is_one_clear_error(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("SVS_CACHE_DIR", str(blocker))  # a file where the folder should be
    pipe = load_pipeline(TINY, backend="onnxruntime")
    with pytest.raises(SVSError, match="set SVS_CACHE_DIR to a writable folder"):
        pipe.predict(np.zeros((64, 64, 3), np.uint8))


def test_backend_option_errors():
    with pytest.raises(SVSError, match="backend must be one of"):
        load_pipeline(TINY, backend="tensorrt")
    with pytest.raises(SVSError, match="bf16 is not available with --backend onnxruntime"):
        load_pipeline(TINY, backend="onnxruntime", precision="bf16")
    result = CliRunner().invoke(app, ["predict", "x.png", "--out", "o", "--backend", "onnx"])
    assert result.exit_code != 0 and "--backend: unknown value 'onnx'" in str(result.exception)
    result = CliRunner().invoke(app, ["eval", "--backend", "onnxruntime", "--precision", "bf16"])
    assert result.exit_code != 0 and "float32 only" in str(result.exception)


# ------------------------------------------------------------------ the command line


def _numbers(tree, prefix=""):
    """{path: number} of a JSON tree (what two runs' scores are compared on)."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _numbers(sub, f"{prefix}/{key}").items()}
    if isinstance(tree, list):
        return {k: v for i, sub in enumerate(tree) for k, v in _numbers(sub, f"{prefix}/{i}").items()}
    return {prefix: tree} if isinstance(tree, (int, float)) and not isinstance(tree, bool) else {}


@needs_shipped
def test_eval_and_the_viewers_export_take_the_backend(tmp_path, pipes, frame):
    import json

    scores = {}
    for backend in ("torch", "onnxruntime"):
        out = tmp_path / f"{backend}.json"
        result = CliRunner().invoke(app, ["eval", "--dataset", "synth", "--num", "1", "--size", "640x192",
                                          "--backend", backend, "--json", str(out)], catch_exceptions=False)
        assert result.exit_code == 0, result.output
        scores[backend] = json.loads(out.read_text())
    assert scores["torch"]["backend"] == "torch" and scores["onnxruntime"]["backend"] == "onnxruntime"
    a, b = (_numbers({k: v for k, v in s.items() if k != "meta"}) for s in scores.values())
    assert a.keys() == b.keys() and len(a) > 10
    for key in a:
        assert b[key] == pytest.approx(a[key], rel=2e-3, abs=0.05), key  # D1 in percent, depth in m
    write_image_rgb(tmp_path / "frame.png", frame)
    result = CliRunner().invoke(app, ["export", str(tmp_path / "frame.png"), "--out", str(tmp_path / "c.ply"),
                                      "--backend", AVAILABLE_RUNTIMES[-1]], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "c.ply").stat().st_size > 1000


@pytest.fixture(scope="module")
def cli_setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    torch.manual_seed(0)
    model = SVSNet(get_preset("tiny"))
    with torch.no_grad():
        model.smn.predicts[-1].bias.fill_(4.0)  # positive disparity everywhere
    ckpt = save_checkpoint(root / "ck", model, "e2e")
    rng = np.random.default_rng(0)
    write_image_rgb(root / "frame.png", rng.integers(0, 256, (120, 400, 3), dtype=np.uint8))
    return root, ckpt


def test_export_onnx_command(cli_setup):
    root, ckpt = cli_setup
    out = root / "model.onnx"
    result = CliRunner().invoke(app, ["export-onnx", "--checkpoint", str(ckpt), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "onnx.checker passed" in result.output and "matches PyTorch in onnxruntime" in result.output
    assert {p.key: p.value for p in onnx.load(str(out)).metadata_props}["svs.checkpoint"] == "ck"
    for args, message in [(["--size", "100x96"], "multiple of 32"), (["--mode", "stereo"], "--mode"),
                          (["--out", str(root / "m.txt")], "must end in .onnx")]:
        argv = ["export-onnx", "--checkpoint", str(ckpt), "--out", str(out), *args]
        result = CliRunner().invoke(app, argv)
        assert result.exit_code != 0 and message in str(result.output) + str(result.exception)


@needs_shipped
def test_predict_with_onnxruntime_writes_the_same_outputs(tmp_path, frame, pipes):
    write_image_rgb(tmp_path / "frame.png", frame)
    outs = {}
    for backend in ("torch", "onnxruntime"):  # the shipped checkpoint: exported by `pipes`
        outs[backend] = tmp_path / f"out-{backend}"
        result = CliRunner().invoke(app, ["predict", str(tmp_path / "frame.png"), "--out", str(outs[backend]),
                                          "--backend", backend])
        assert result.exit_code == 0, result.output
    for name in ("frame_disparity.npy", "frame_depth.npy", "frame_prob_disparity.npy"):
        a, b = load_npy(outs["torch"] / name), load_npy(outs["onnxruntime"] / name)
        assert a.shape == b.shape == ((192, 640) if "prob" not in name else (96, 320))
        finite = np.isfinite(a) & np.isfinite(b)  # depth is +inf where disparity is 0
        assert finite.mean() > 0.9
        assert np.abs(a - b)[finite].mean() < 0.005 * np.abs(a[finite]).mean()


@pytest.mark.slow
def test_cli_errors_are_one_line(cli_setup, tmp_path):
    """Through the real console script: a missing runtime (a stand-in package that fails to
    import) and a mismatched --onnx file are one error: line, exit 2, no traceback."""
    root, ckpt = cli_setup
    fake = tmp_path / "fake"
    (fake / "onnxruntime").mkdir(parents=True)
    (fake / "onnxruntime" / "__init__.py").write_text("raise ImportError('simulated: not installed')\n")
    env = {**os.environ, "PYTHONPATH": str(fake), "OMP_NUM_THREADS": "1"}
    frame = str(root / "frame.png")
    proc = subprocess.run([str(SVS), "predict", frame, "--out", str(tmp_path / "o"), "--checkpoint", str(ckpt),
                           "--backend", "onnxruntime"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "error: --backend onnxruntime needs the onnxruntime package, which is not installed: "
        "pip install 'svs[onnx]'"]
    other = tmp_path / "other.onnx"
    export_onnx(SVSNet(get_preset("tiny")), other, verify=False)  # fresh random weights
    env.pop("PYTHONPATH")
    proc = subprocess.run([str(SVS), "predict", frame, "--out", str(tmp_path / "o"), "--checkpoint", str(ckpt),
                           "--backend", AVAILABLE_RUNTIMES[-1], "--onnx", str(other)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "weights (sha256)" in proc.stderr and "export it again" in proc.stderr
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


@pytest.mark.skipif(not (SHIPPED_DIR / DEFAULT_CHECKPOINT / "config.json").is_file(), reason="no shipped default")
def test_the_default_canonical_checkpoint_runs_in_both_runtimes(frame):
    """The default (a MobileNetV2 VSN in the canonical camera) exports and matches torch."""
    ref = load_pipeline(DEFAULT_CHECKPOINT)
    want = ref.predict(frame).disparity_px  # 640x192: the export size, one graph
    for backend in AVAILABLE_RUNTIMES:
        pipe = load_pipeline(DEFAULT_CHECKPOINT, backend=backend)
        assert pipe.runner is not None
        got = pipe.predict(frame).disparity_px
        assert np.abs(got - want).mean() < 1e-3 * want.mean(), backend
