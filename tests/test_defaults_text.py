"""The README, the model card and every ``--help`` name the checkpoints the code defaults to.

The expected names come from ``svs_model.config.DEFAULT_CHECKPOINT`` / ``SYNTH_CHECKPOINT``:
when the default changes, these tests say which sentence to update."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer

from svs_model.cli.main import app
from svs_model.config import DEFAULT_CHECKPOINT, SYNTH_CHECKPOINT

REPO = Path(__file__).resolve().parents[1]
NAME = r"`((?:tiny|mobile2?|small|paper)-[a-z0-9-]+)`"
# phrases that call a checkpoint the default
DEFAULT_PHRASES = (NAME + r",? (?:is )?the default", r"the default " + NAME, r"\(default " + NAME,
                   r"^\| " + NAME + r" \|.*\*\*the default\*\*")
# command -> the default its --checkpoint must show (eval's is None, resolved to DEFAULT_CHECKPOINT)
COMMANDS = {"predict": DEFAULT_CHECKPOINT, "eval": DEFAULT_CHECKPOINT, "log": DEFAULT_CHECKPOINT,
            "view": DEFAULT_CHECKPOINT, "export": DEFAULT_CHECKPOINT, "export-onnx": DEFAULT_CHECKPOINT,
            "demo": SYNTH_CHECKPOINT}


def _read(path: Path) -> str:
    return (REPO / path).read_text(encoding="utf-8")


@pytest.mark.parametrize("doc", ["README.md", "svs_model/weights/README.md", "docs/method.md"])
def test_docs_call_only_the_default_checkpoint_the_default(doc):
    text = _read(Path(doc))
    named = [m for pat in DEFAULT_PHRASES for m in re.findall(pat, text, re.MULTILINE)]
    assert all(n == DEFAULT_CHECKPOINT for n in named), (doc, named, DEFAULT_CHECKPOINT)


def test_readme_states_both_defaults():
    text = " ".join(_read(Path("README.md")).split())  # one line: phrases may wrap
    assert f"(default `{DEFAULT_CHECKPOINT}`" in text, f"README [model]: say 'default `{DEFAULT_CHECKPOINT}`'"
    assert f"`svs demo`: `{SYNTH_CHECKPOINT}`" in text
    assert f"runs the shipped `{SYNTH_CHECKPOINT}` checkpoint on three SVS-Synth scenes" in text
    card = " ".join(_read(Path("svs_model/weights/README.md")).split())
    assert f"| `{DEFAULT_CHECKPOINT}` |" in card and "**the default**" in card


def _checkpoint_param(command: str):
    group = typer.main.get_command(app)
    return next(p for p in group.commands[command].params if "--checkpoint" in p.opts)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_names_the_default_the_command_uses(command):
    param = _checkpoint_param(command)
    want = COMMANDS[command]
    assert param.default == (None if command == "eval" else want)
    assert f"(default {want};" in param.help, param.help
    # no other checkpoint is called a default anywhere in the text
    assert set(re.findall(r"default[: ]+((?:tiny|mobile2?|small|paper)-[a-z0-9-]+)", param.help)) == {want}, param.help
    # every other shipped checkpoint is offered
    shipped = sorted(p.name for p in (REPO / "svs_model" / "weights").iterdir() if (p / "config.json").is_file())
    assert all(n in param.help for n in shipped)
