"""The widgets of one visitor's page, and where they sit: the 3D view takes the window;
one column on the right holds the controls (tabs) above the maps (tabs).

``build_controls`` creates every widget as an attribute of the session and wires it to the
session's callbacks; it holds no logic of its own."""

from __future__ import annotations

import functools

import numpy as np

from svs_viz.clean import DEFAULT_EDGE_PX_PER_PX
from svs_viz.explorer.cloud import VIEWS
from svs_viz.explorer.downloads import DOWNLOADS
from svs_viz.explorer.maps import DISPARITY_CMAPS, RANGE_MODES
from svs_viz.explorer.page import PIXEL_FIELD_LABEL, page_script_html

COLUMN_WIDTH_PX = 440        # the right-hand column; the 3D view gets the rest (>= 65 % at 1280)
COLOUR_MODES = ("RGB", "depth", "error")
PANEL_LABELS = {"input": "input", "depth": "depth", "disparity": "disparity",
                "error": "error (KITTI log colours)", "right": "synthetic right view",
                "right_real": "real right view", "entropy": "entropy (uncertainty)",
                "prob_slice": "P_d"}
COMPARE_PAIRS = ("input | depth", "input | disparity", "synthetic | real right view",
                 "input | synthetic right view")
COMPARE_SOURCES = {"input | depth": ("input", "depth"), "input | disparity": ("input", "disparity"),
                   "synthetic | real right view": ("right", "right_real"),
                   "input | synthetic right view": ("input", "right")}


def _blank() -> np.ndarray:
    return np.full((8, 8, 3), 245, np.uint8)


def build_controls(s, depth_cap_m: float, num_disparities: int) -> None:
    """Create session ``s``'s widgets (attributes of ``s``) and wire their callbacks."""
    gui = s.gui
    gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
    gui.set_panel_label("svs depth explorer")
    gui.main_panel.dock_right()
    gui.main_panel.set_width(COLUMN_WIDTH_PX)
    s.page_html = gui.add_html(page_script_html(list(PANEL_LABELS.values())))
    s.header_md = gui.add_markdown("")
    s.pixel_text = gui.add_text(PIXEL_FIELD_LABEL, "", hint="type u, v (pixels of the input), or "
                                "click the 3D view or any map")
    s.pixel_md = gui.add_markdown("no pixel picked yet: click the cloud or a map")
    s.status_md = gui.add_markdown("")
    d = num_disparities
    tabs = gui.add_tab_group()
    with tabs.add_tab("Frame"):
        s.frame_pick = gui.add_dropdown("frame", ["-"], initial_value="-")
        s.nav = gui.add_button_group("frame", ("previous", "next"))
        s.examples = gui.add_button_group("examples", s.app.example_labels()) \
            if s.app.example_labels() else None
        s.model_pick = gui.add_dropdown("checkpoint", s.app.models.names,
                                        initial_value=s.state.model)
        s.method = gui.add_dropdown("method", ["SVS"], initial_value="SVS")
        s.busy_bar = gui.add_progress_bar(100.0, animated=True, visible=False)
        s.frame_md = gui.add_markdown("")
        s.note_md = gui.add_markdown("")
        s.scores_md = gui.add_markdown("")
    with tabs.add_tab("View"):
        s.view_buttons = gui.add_button_group("camera", VIEWS)
        s.grid_box = gui.add_checkbox("ground grid (at the camera's height)", True)
        s.depth_cap = gui.add_slider("depth cap (m)", 1.0, float(depth_cap_m), 0.5, float(depth_cap_m))
        s.hide_far = gui.add_checkbox("hide sky and far (beyond the 98th percentile)", False)
        s.edge = gui.add_slider("flying-pixel filter (px/px)", 0.0, 5.0, 0.05, DEFAULT_EDGE_PX_PER_PX,
                                hint="drop points whose disparity changes faster than this per "
                                     "pixel (a depth edge the network blurred); 0 = off")
        log_d = round(float(np.log(d)), 2)
        s.max_entropy = gui.add_slider("max entropy (nats)", 0.0, log_d, 0.01, log_d,
                                       hint=f"hide uncertain pixels; log D = {log_d:.2f} keeps all")
        s.point_size = gui.add_slider("point size", 0.005, 0.2, 0.005, 0.04)
        s.colour_mode = gui.add_dropdown("colour", COLOUR_MODES, initial_value="RGB")
        s.overlay_gt = gui.add_checkbox("overlay ground truth (sparse green)", False)
        s.cloud_md = gui.add_markdown("")
        s.cloud_legend = gui.add_image(_blank(), format="png", visible=False)
    if s.app.can_upload:
        with tabs.add_tab("Upload"):
            s.upload_md = gui.add_markdown(
                "Upload a left image (PNG, JPEG, BMP, TIFF, WebP; up to 40 MB, 16 MP); first, "
                "optionally, its right view (same size) and a calibration (KITTI calib, "
                "Middlebury calib.txt, camera.json), or type fx / baseline. Only this tab sees "
                "them" + (", unless it lists shared uploads." if s.app.uploads.shared else "."))
            s.fx_text = gui.add_text("fx (px, optional)", "")
            s.baseline_text = gui.add_text("baseline (m, optional)", "")
            s.upload_right = gui.add_upload_button("right view (optional)", mime_type="image/*")
            s.upload_calib = gui.add_upload_button("calibration (optional)")
            s.upload_image = gui.add_upload_button("upload image", mime_type="image/*", color="blue")
            s.pending_md = gui.add_markdown("")
            s.clear_pending = gui.add_button("clear right view and calibration")
            s.clear_uploads = gui.add_button("clear my uploads")
            s.show_shared = gui.add_checkbox("list other tabs' uploads", False) \
                if s.app.uploads.shared else None
    with tabs.add_tab("Download"):
        s.download_buttons = {kind: gui.add_button(label) for kind, label in DOWNLOADS.items()}
        s.export_button = gui.add_button("save cloud on the server (PLY)")
        s.export_md = gui.add_markdown("")

    s.maps_window = gui.add_panel()
    with s.maps_window.add_tab("Maps"):
        s.range_mode = gui.add_dropdown("colour range", RANGE_MODES, initial_value=RANGE_MODES[0])
        s.disp_cmap = gui.add_dropdown("disparity colours", DISPARITY_CMAPS,
                                       initial_value=DISPARITY_CMAPS[0])
        s.panels = {}
        for name in ("input", "depth", "disparity", "error", "right", "right_real", "entropy"):
            s.panels[name] = gui.add_image(_blank(), label=PANEL_LABELS[name], format="jpeg",
                                           jpeg_quality=88)
        s.channel = gui.add_slider("disparity channel d", 0, d - 1, 1, d // 2,
                                   hint="shows P_d; magenta = pixels whose argmax is d")
        s.auto_contrast = gui.add_checkbox("auto-contrast P_d", True)
        s.slice_image = gui.add_image(_blank(), label=PANEL_LABELS["prob_slice"], format="jpeg",
                                      jpeg_quality=88)
    with s.maps_window.add_tab("P(d)"):
        s.pixel_plot = gui.add_image(_blank(), label="P(d) of the picked pixel", format="png")
        s.pixel_table_md = gui.add_markdown("")
    with s.maps_window.add_tab("Compare"):
        s.compare_pair = gui.add_dropdown("compare", COMPARE_PAIRS, initial_value=COMPARE_PAIRS[0])
        s.compare_pos = gui.add_slider("wipe (left | right)", 0.0, 1.0, 0.01, 0.5)
        s.compare_image = gui.add_image(_blank(), label="", format="jpeg", jpeg_quality=88)
    s.maps_window.dock_below(gui.main_panel)

    s.nav.on_click(s.on_nav)
    s.frame_pick.on_update(s.on_frame_pick)
    if s.examples is not None:
        s.examples.on_click(s.on_example)
    s.model_pick.on_update(s.on_model)
    s.method.on_update(s.on_method)
    s.view_buttons.on_click(s.on_view)
    s.grid_box.on_update(s.on_grid)
    s.pixel_text.on_update(s.on_pixel_text)
    s.channel.on_update(s.on_slice_option)
    s.auto_contrast.on_update(s.on_slice_option)
    s.depth_cap.on_update(s.on_depth_option)
    s.range_mode.on_update(s.on_depth_option)
    s.disp_cmap.on_update(s.on_method)
    for w in (s.edge, s.max_entropy, s.colour_mode, s.overlay_gt, s.hide_far):
        w.on_update(s.on_cloud_option)
    s.point_size.on_update(s.on_point_size)
    s.export_button.on_click(s.on_export)
    for kind, button in s.download_buttons.items():
        button.on_click(functools.partial(s.on_download, kind))
    s.compare_pair.on_update(s.on_compare)
    s.compare_pos.on_update(s.on_compare)
    if s.app.can_upload:
        s.upload_image.on_upload(s.on_upload_image)
        s.upload_right.on_upload(s.on_upload_right)
        s.upload_calib.on_upload(s.on_upload_calib)
        s.clear_pending.on_click(s.on_clear_pending)
        s.clear_uploads.on_click(s.on_clear_uploads)
        if s.show_shared is not None:
            s.show_shared.on_update(s.on_show_shared)
