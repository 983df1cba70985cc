"""The viser explorer, one idea per file:

- ``app``: the server side shared by every tab (frames, checkpoints, uploads, queue, cache)
- ``session``: one tab's explorer (its frames, the 3D scene, the cloud);
  ``controls``: its widgets and layout; ``panels``: its 2D maps; ``callbacks``: its widget
  callbacks; ``uploads_flow``: its uploads, from the button to a frame
- ``state``: per-visitor state and the bounded server-wide stores
- ``uploads``: upload checks, camera checks, the upload queue
- ``maps``: colour ranges and colour maps; ``cloud``: cloud data, ground grid, camera views
- ``picking``: click -> pixel and the pixel readout; ``scores``: per-frame scores as `svs eval`
- ``downloads``: the files the Download buttons send; ``models``: the checkpoint choice
- ``page``: the page title and script; ``server``: start, stop, signals, temp folder
- ``scripted``: ``Explorer``, one server-wide session over fixed results (scripts, benchmarks)

The names below are the explorer's public entry point (the commands import them from here).
"""

from svs_viz.explorer.app import ExplorerApp
from svs_viz.explorer.models import ModelChoice
from svs_viz.explorer.scripted import Explorer
from svs_viz.explorer.server import check_port_free, serve_forever, start_server

__all__ = ["Explorer", "ExplorerApp", "ModelChoice", "check_port_free", "serve_forever", "start_server"]
