"""The explorer's old import path: ``svs_viz.explorer`` is its public entry point
(``start_server``, ``serve_forever``, ``check_port_free``, ``ExplorerApp``, ``ModelChoice``,
``Explorer``). This module re-exports them and warns, for one release."""

from __future__ import annotations

import warnings

from svs_viz.explorer import (
    Explorer,
    ExplorerApp,
    ModelChoice,
    check_port_free,
    serve_forever,
    start_server,
)

__all__ = ["Explorer", "ExplorerApp", "ModelChoice", "check_port_free", "serve_forever",
           "start_server"]

warnings.warn("svs_viz.viser_app is deprecated; import from svs_viz.explorer", DeprecationWarning,
              stacklevel=2)
