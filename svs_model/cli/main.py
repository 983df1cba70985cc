"""The ``svs`` console script. Each subcommand lives in its own module under
``svs_model.cli`` and imports its heavy dependencies (torch, rerun, viser) inside the
command body, so ``svs --help`` stays fast."""

from __future__ import annotations

import importlib
import sys

import typer

from svs_model.errors import SVSError

app = typer.Typer(
    name="svs",
    help="Single View Stereo Matching: synthesise a right view, then match stereo.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# (command name, module under svs_model.cli, function name)
COMMANDS = [
    ("synth", "synth", "synth"),
    ("eval-depth", "evaluate", "eval_depth"),
    ("eval-stereo", "evaluate", "eval_stereo"),
    ("predict", "predict", "predict"),
    ("export-onnx", "export_onnx", "export_onnx"),
    ("eval", "eval_model", "eval_model"),
    ("train", "train", "train"),
    ("reproduce", "reproduce", "reproduce"),
    ("heldout", "heldout", "heldout"),
    ("road", "heldout", "road"),
    ("log", "viz", "log"),
    ("view", "viz", "view"),
    ("export", "viz", "export"),
    ("demo", "viz", "demo"),
]

# Every command's module must import: a broken one fails `svs` loudly rather than
# silently dropping its subcommand.
for _name, _module, _func in COMMANDS:
    app.command(_name)(getattr(importlib.import_module(f"svs_model.cli.{_module}"), _func))


def main() -> None:
    """Entry point: user-facing errors, ours and the option parser's, become one line on
    stderr and exit code 2."""
    try:
        # standalone_mode=False: the parser raises its usage errors instead of printing a box
        code = app(standalone_mode=False)
    except typer.TyperException as e:  # typer's bundled click: usage errors, bad values
        ctx = getattr(e, "ctx", None)
        if type(e).__name__ == "NoArgsIsHelpError" and ctx is not None:
            print(ctx.get_help())
            sys.exit(2)
        message = e.format_message() if hasattr(e, "format_message") else str(e)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        print(f"error: {message}{hint}", file=sys.stderr)
        sys.exit(getattr(e, "exit_code", 2) or 2)
    except SVSError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:  # the environment failed where no check looked (an I/O error, say)
        where = f"{e.filename}: " if e.filename else ""
        print(f"error: {where}{e.strerror or e}", file=sys.stderr)
        sys.exit(2)
    except (KeyboardInterrupt, typer.Abort):
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
