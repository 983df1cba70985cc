"""The checkpoints a visitor can choose in the page: every shipped checkpoint that can run
single-view stereo (found in ``svs_model/weights/`` when the server starts) and any folder
given on the command line. Pipelines are opened on first use and kept (they are small)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

from svs_model.errors import SVSError


def runnable_shipped() -> list[str]:
    """Shipped checkpoint names whose weights hold every part ``svs`` mode needs
    (stage-only checkpoints such as tiny-vsn would show random-weight output)."""
    from svs_model.checkpoint import shipped_names
    from svs_model.pipeline import require_parts

    names = []
    for name in shipped_names():
        try:
            require_parts("svs", name)
        except SVSError:
            continue
        names.append(name)
    return names


def checkpoint_label(name_or_folder: str) -> str:
    """What the page calls a checkpoint: a shipped name as is, a folder by its path."""
    return str(name_or_folder)


class ModelChoice:
    """Names -> pipelines (``predict`` as SVSPipeline's), opened lazily by ``opener``.

    Args:
        initial: the name shown first; its pipeline ``initial_pipeline`` is already open.
        names: every choice, in dropdown order (``initial`` is added when missing).
        opener: name -> pipeline (``svs_viz.frames.open_pipeline`` in the CLI).
    """

    def __init__(self, initial: str, initial_pipeline, names: list[str] | None = None,
                 opener: Callable[[str], object] | None = None):
        self.initial = str(initial)
        self.names = [str(n) for n in (names or [])]
        if self.initial not in self.names:
            self.names.insert(0, self.initial)
        self._opener = opener
        self._pipelines = {self.initial: initial_pipeline}
        self._lock = threading.Lock()
        self.load_seconds: dict[str, float] = {}

    def pipeline(self, name: str):
        """The pipeline of ``name``, opened now when it was not yet; SVSError if it fails."""
        import time

        if name not in self.names:
            raise SVSError(f"checkpoint {name!r} is not offered here ({', '.join(self.names)})")
        with self._lock:
            if name not in self._pipelines:
                if self._opener is None:
                    raise SVSError(f"checkpoint {name!r} cannot be opened here")
                t0 = time.perf_counter()
                try:
                    self._pipelines[name] = self._opener(name)
                except SVSError:
                    raise
                except (Exception, MemoryError) as e:  # noqa: BLE001 - a bad folder is one line in its tab
                    # svs_model checks config types and ranges on load; anything it lets
                    # through still ends as one line here, not a traceback in the page
                    first = (str(e).strip().splitlines() or [""])[0][:200]
                    raise SVSError(f"checkpoint {name}: cannot be opened ({type(e).__name__}: "
                                   f"{first})") from None
                self.load_seconds[name] = time.perf_counter() - t0
            return self._pipelines[name]


def cli_model_choice(checkpoint: str | None, extra: list[Path], pipeline, backend: str,
                     precision: str, device: str) -> ModelChoice:
    """The choice ``svs view`` offers: ``checkpoint`` (or the shipped default) first, then
    every runnable shipped checkpoint, then the ``--extra-checkpoint`` folders."""
    from svs_model.config import DEFAULT_CHECKPOINT
    from svs_viz.frames import open_pipeline

    initial = checkpoint or DEFAULT_CHECKPOINT
    names = [initial] + [n for n in runnable_shipped() if n != initial]
    names += [str(p) for p in extra if str(p) not in names]
    return ModelChoice(initial, pipeline, names,
                       lambda name: open_pipeline(name, backend, precision, device))
