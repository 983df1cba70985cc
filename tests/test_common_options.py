"""Issue 13, item 10: the options of the commands that run the model (--checkpoint,
--precision, --device, --backend, the camera) are the same everywhere: listed by every
command's --help with one help text and default, and passed through to ``load_pipeline``.

The bad values (one error line, exit 2, before torch loads) are rows of tests/test_bad_input.py."""

from __future__ import annotations

import re
import socket

import pytest
import typer
from typer.testing import CliRunner
from viz_fakes import FakePipeline, textured_image

from svs_model.cli import common_options as co
from svs_model.cli.main import app
from svs_model.config import DEFAULT_CHECKPOINT
from svs_model.io_utils import write_image_rgb
from svs_model.runtime import BACKEND_HELP

runner = CliRunner()

MODEL_COMMANDS = ("predict", "eval", "view", "log", "export", "demo")
# `svs eval` has none: its datasets bring their own calibration, which a command-line camera
# would silently replace in the metrics.
CAMERA_COMMANDS = ("predict", "view", "log", "export", "demo")

# option -> (help, default) on every command that has it
EXPECTED = {
    "--checkpoint": (co.CHECKPOINT_HELP, DEFAULT_CHECKPOINT),
    "--precision": (co.PRECISION_HELP, "fp32"),
    "--device": (co.DEVICE_HELP, "cpu"),
    "--backend": (BACKEND_HELP, "torch"),
    "--calib": (co.CALIB_HELP, None),
    "--fx": (co.FX_HELP, None),
    "--fy": (co.FY_HELP, None),
    "--cx": (co.CX_HELP, None),
    "--cy": (co.CY_HELP, None),
    "--baseline": (co.BASELINE_HELP, None),
}


def _listed_options(command: str) -> set[str]:
    result = runner.invoke(app, [command, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    # each option row starts with its name, after the box border and the required star
    return set(re.findall(r"^\W*(--[a-z][a-z0-9-]*)", result.output, re.MULTILINE))


@pytest.mark.parametrize("command", MODEL_COMMANDS)
def test_help_lists_the_common_options(command):
    listed = _listed_options(command)
    assert set(co.MODEL_OPTIONS) <= listed, set(co.MODEL_OPTIONS) - listed
    if command in CAMERA_COMMANDS:
        assert set(co.CAMERA_OPTIONS) <= listed, set(co.CAMERA_OPTIONS) - listed
    else:
        assert not set(co.CAMERA_OPTIONS) & listed


def _param(command: str, option: str):
    group = typer.main.get_command(app)
    return next((p for p in group.commands[command].params if option in p.opts), None)


@pytest.mark.parametrize("option", [*co.MODEL_OPTIONS, *co.CAMERA_OPTIONS])
def test_common_options_have_one_help_text_and_default(option):
    help_text, default = EXPECTED[option]
    commands = MODEL_COMMANDS if option in co.MODEL_OPTIONS else CAMERA_COMMANDS
    for command in commands:
        param = _param(command, option)
        assert param is not None, (command, option)
        if command == "eval" and option == "--checkpoint":
            # None: --vsn-from / --smn-from may stand in; the network methods then take the default
            assert param.default is None and param.help.startswith(help_text), param.help
            assert DEFAULT_CHECKPOINT in param.help
            continue
        if command == "demo" and option == "--checkpoint":
            # the demo's SVS-Synth scenes keep the synth-trained checkpoint
            from svs_model.config import SYNTH_CHECKPOINT

            assert param.default == SYNTH_CHECKPOINT != DEFAULT_CHECKPOINT
            assert param.help.startswith(co.SYNTH_CHECKPOINT_HELP) and SYNTH_CHECKPOINT in param.help
            continue
        assert (param.help, param.default) == (help_text, default), (command, option)


@pytest.fixture
def recorded(monkeypatch):
    """``svs_model.load_pipeline`` replaced by a recorder that returns a fake pipeline."""
    calls: list[dict] = []

    def fake_load_pipeline(checkpoint_dir=None, **kwargs):
        calls.append({"checkpoint": checkpoint_dir, **kwargs})
        return FakePipeline((160, 48), 17)

    monkeypatch.setattr("svs_model.load_pipeline", fake_load_pipeline, raising=False)
    return calls


@pytest.fixture
def image(tmp_path):
    path = tmp_path / "frame.png"
    write_image_rgb(path, textured_image(96, 320))
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _check_call(calls: list[dict], checkpoint: str = DEFAULT_CHECKPOINT) -> None:
    assert len(calls) == 1, calls
    call = calls[0]
    assert (call["checkpoint"], call["precision"], call["device"], call["backend"]) == \
        (checkpoint, "bf16", "cpu", "torch"), call


def test_export_passes_precision_and_device_to_the_pipeline(tmp_path, image, recorded):
    out = tmp_path / "c.ply"
    result = runner.invoke(app, ["export", str(image), "--out", str(out), "--precision", "bf16",
                                 "--device", "cpu", "--fx", "500", "--baseline", "0.5"])
    assert result.exit_code == 0, (result.output, result.exception)
    _check_call(recorded)
    assert recorded[0]["preset"] is None  # the checkpoint brings its own preset
    assert out.is_file()


def test_log_passes_precision_and_a_named_checkpoint(tmp_path, image, recorded):
    out = tmp_path / "x.rrd"
    result = runner.invoke(app, ["log", str(image), "--rrd", str(out), "--precision", "bf16",
                                 "--checkpoint", "tiny-e2e"])
    assert result.exit_code == 0, (result.output, result.exception)
    _check_call(recorded, "tiny-e2e")
    assert out.is_file()


def test_view_passes_precision_and_device(monkeypatch, image, recorded):
    monkeypatch.setattr("svs_viz.explorer.serve_forever", lambda server: server.stop())
    result = runner.invoke(app, ["view", str(image), "--port", str(_free_port()), "--precision", "bf16",
                                 "--out", str(image.parent / "view_out")])
    assert result.exit_code == 0, (result.output, result.exception)
    _check_call(recorded)


def test_demo_passes_precision_and_device(monkeypatch, tmp_path, recorded):
    import svs_viz.demo

    real_run_demo = svs_viz.demo.run_demo

    def small_demo(*args, **kwargs):  # one small scene: the wiring, not the rendering, is tested
        return real_run_demo(*args, **kwargs, scenes=((0, "driving"),), size_wh=(160, 48))

    monkeypatch.setattr("svs_viz.demo.run_demo", small_demo)
    result = runner.invoke(app, ["demo", "--no-serve", "--out", str(tmp_path / "demo"),
                                 "--precision", "bf16", "--device", "cpu"])
    assert result.exit_code == 0, (result.output, result.exception)
    from svs_model.config import SYNTH_CHECKPOINT

    _check_call(recorded, checkpoint=SYNTH_CHECKPOINT)  # synth scenes: the synth-trained model
    assert (tmp_path / "demo" / "svs_demo.rrd").is_file()


# rows of the README's Commands table that show every option ([model] and [camera] stand
# for the common ones); `svs eval`'s row names only the main ones
FULL_ROWS = ("predict", "view", "log", "export", "demo")


@pytest.mark.parametrize("command", FULL_ROWS)
def test_readme_row_shows_every_option(command):
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith(f"| `svs {command} "))
    usage = row.split("`")[1]
    shown = set(re.findall(r"--[a-z][a-z0-9-]*", usage))
    shown |= set(co.MODEL_OPTIONS) if "[model]" in usage else set()
    shown |= set(co.CAMERA_OPTIONS) if "[camera]" in usage else set()
    group = typer.main.get_command(app)
    options = {opt for p in group.commands[command].params for opt in p.opts if opt.startswith("--")}
    assert options - {"--help"} <= shown, options - {"--help"} - shown
