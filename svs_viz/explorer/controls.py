"""The widgets of one visitor's page, and where they sit: the 3D view takes the window;
one column on the right holds the controls (tabs) above the maps (tabs).

``build_controls`` creates every widget, grouped by the tab that holds it, into typed
dataclasses (``Controls``); it holds no logic and wires no callback (``callbacks.wire``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from svs_model.camera import KITTI_BASELINE_M, KITTI_FX
from svs_viz.clean import DEFAULT_EDGE_PX_PER_PX
from svs_viz.explorer.camera_presets import PRESETS
from svs_viz.explorer.cloud import VIEWS
from svs_viz.explorer.downloads import DOWNLOADS
from svs_viz.explorer.maps import DISPARITY_CMAPS, RANGE_MODES
from svs_viz.explorer.page import EVENTS_FIELD_LABEL, PIXEL_FIELD_LABEL, page_script_html

COLUMN_WIDTH_PX = 440        # the right-hand column; the 3D view gets the rest (>= 65 % at 1280)
COLOUR_MODES = ("RGB", "depth", "error")
MAP_NAMES = ("input", "depth", "disparity", "error", "right", "right_real", "entropy")
PANEL_LABELS = {"input": "input", "depth": "depth", "disparity": "disparity",
                "error": "error (KITTI log colours)", "right": "synthetic right view",
                "right_real": "real right view", "entropy": "entropy (uncertainty)",
                "prob_slice": "P_d", "compare": "compare (drag to wipe)"}
COMPARE_MAPS = ("input", "depth", "disparity", "error", "synthetic right view", "real right view",
                "entropy")
COMPARE_KEYS = {"input": "input", "depth": "depth", "disparity": "disparity", "error": "error",
                "synthetic right view": "right", "real right view": "right_real",
                "entropy": "entropy"}
SAME_CHECKPOINT = "(the same checkpoint)"
COMPARE_LAYOUTS = ("wipe", "side by side")


@dataclass
class Header:
    """Above the tabs: what is shown, the pixel field and readout, the status line."""

    page_html: viser.GuiHtmlHandle
    header_md: viser.GuiMarkdownHandle
    status_md: viser.GuiMarkdownHandle
    pixel_text: viser.GuiTextHandle
    pixel_md: viser.GuiMarkdownHandle
    page_events: viser.GuiTextHandle   # written by the page script (hidden), read by the server


@dataclass
class FrameTab:
    frame_pick: viser.GuiDropdownHandle
    nav: viser.GuiButtonGroupHandle
    examples: viser.GuiButtonGroupHandle | None
    model_pick: viser.GuiDropdownHandle
    method: viser.GuiDropdownHandle
    busy_bar: viser.GuiProgressBarHandle
    frame_md: viser.GuiMarkdownHandle
    note_md: viser.GuiMarkdownHandle
    scores_md: viser.GuiMarkdownHandle


@dataclass
class ViewTab:
    view_buttons: viser.GuiButtonGroupHandle
    grid_box: viser.GuiCheckboxHandle
    depth_cap: viser.GuiSliderHandle
    hide_far: viser.GuiCheckboxHandle
    edge: viser.GuiSliderHandle
    max_entropy: viser.GuiSliderHandle
    point_size: viser.GuiSliderHandle
    colour_mode: viser.GuiDropdownHandle
    overlay_gt: viser.GuiCheckboxHandle
    cloud_md: viser.GuiMarkdownHandle
    cloud_legend: viser.GuiImageHandle


@dataclass
class MeasureTab:
    """Two-point distance (3D view and maps) and the fitted ground plane."""

    measure_box: viser.GuiCheckboxHandle
    measure_clear: viser.GuiButtonHandle
    measure_md: viser.GuiMarkdownHandle
    ground_md: viser.GuiMarkdownHandle


@dataclass
class CameraTab:
    """The camera the frame used, and presets to re-run it with."""

    camera_md: viser.GuiMarkdownHandle
    preset: viser.GuiDropdownHandle
    fov_deg: viser.GuiNumberHandle
    fx_px: viser.GuiNumberHandle
    baseline_m: viser.GuiNumberHandle
    rerun: viser.GuiButtonHandle


@dataclass
class UploadTab:
    upload_md: viser.GuiMarkdownHandle
    fx_text: viser.GuiTextHandle
    baseline_text: viser.GuiTextHandle
    upload_right: viser.GuiUploadButtonHandle
    upload_calib: viser.GuiUploadButtonHandle
    upload_gt: viser.GuiUploadButtonHandle
    upload_image: viser.GuiUploadButtonHandle
    pending_md: viser.GuiMarkdownHandle
    clear_pending: viser.GuiButtonHandle
    clear_uploads: viser.GuiButtonHandle
    show_shared: viser.GuiCheckboxHandle | None


@dataclass
class DownloadTab:
    download_buttons: dict[str, viser.GuiButtonHandle]
    export_button: viser.GuiButtonHandle
    export_md: viser.GuiMarkdownHandle


@dataclass
class MapsWindow:
    """The panel below the controls: maps, P(d), the comparison, the geometry views."""

    window: object   # viser's PanelHandle
    range_mode: viser.GuiDropdownHandle
    disp_cmap: viser.GuiDropdownHandle
    panels: dict[str, viser.GuiImageHandle]
    channel: viser.GuiSliderHandle
    auto_contrast: viser.GuiCheckboxHandle
    slice_image: viser.GuiImageHandle
    pixel_plot: viser.GuiImageHandle
    pixel_table_md: viser.GuiMarkdownHandle
    compare_a: viser.GuiDropdownHandle
    compare_b: viser.GuiDropdownHandle
    compare_model: viser.GuiDropdownHandle
    compare_layout: viser.GuiDropdownHandle
    compare_pos: viser.GuiSliderHandle
    compare_image: viser.GuiImageHandle
    side_view: viser.GuiImageHandle
    bev_view: viser.GuiImageHandle
    error_plot: viser.GuiImageHandle


@dataclass
class Controls:
    """Every widget of one tab's page, by the tab that holds it."""

    header: Header
    frame: FrameTab
    view: ViewTab
    measure: MeasureTab
    camera: CameraTab
    upload: UploadTab | None
    download: DownloadTab
    maps: MapsWindow


def _blank() -> np.ndarray:
    return np.full((8, 8, 3), 245, np.uint8)


def build_controls(gui, example_labels: list[str], model_names: list[str], model: str,
                   can_upload: bool, shared_uploads: bool, depth_cap_m: float,
                   num_disparities: int) -> Controls:
    """Create one tab's widgets on ``gui`` (a tab's or the server's ``GuiApi``)."""
    gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
    gui.set_panel_label("svs depth explorer")
    gui.main_panel.dock_right()
    gui.main_panel.set_width(COLUMN_WIDTH_PX)
    header = Header(gui.add_html(page_script_html(list(PANEL_LABELS.values()), PANEL_LABELS["compare"])),
                    gui.add_markdown(""), gui.add_markdown(""),
                    gui.add_text(PIXEL_FIELD_LABEL, "", hint="type u, v (pixels of the input), or "
                                 "click the 3D view or any map"),
                    gui.add_markdown("no pixel picked yet: click the cloud or a map"),
                    gui.add_text(EVENTS_FIELD_LABEL, ""))
    d = num_disparities
    tabs = gui.add_tab_group()
    with tabs.add_tab("Frame"):
        # the scores first: at 1280x720 they must show without scrolling the tab
        scores_md = gui.add_markdown("")
        frame = FrameTab(
            gui.add_dropdown("frame", ["-"], initial_value="-"),
            gui.add_button_group("frame", ("previous", "next")),
            gui.add_button_group("examples", example_labels) if example_labels else None,
            gui.add_dropdown("checkpoint", model_names, initial_value=model),
            gui.add_dropdown("method", ["SVS"], initial_value="SVS"),
            gui.add_progress_bar(100.0, animated=True, visible=False),
            gui.add_markdown(""), gui.add_markdown(""), scores_md)
    with tabs.add_tab("View"):
        log_d = round(float(np.log(d)), 2)
        view = ViewTab(
            gui.add_button_group("camera", VIEWS),
            gui.add_checkbox("ground grid (on the fitted ground plane)", True),
            gui.add_slider("depth cap (m)", 1.0, float(depth_cap_m), 0.5, float(depth_cap_m)),
            gui.add_checkbox("hide sky and far (beyond the 98th percentile)", False),
            gui.add_slider("flying-pixel filter (px/px)", 0.0, 5.0, 0.05, DEFAULT_EDGE_PX_PER_PX,
                           hint="drop points whose disparity changes faster than this per "
                                "pixel (a depth edge the network blurred); 0 = off"),
            gui.add_slider("max entropy (nats)", 0.0, log_d, 0.01, log_d,
                           hint=f"hide uncertain pixels; log D = {log_d:.2f} keeps all"),
            gui.add_slider("point size", 0.005, 0.2, 0.005, 0.04),
            gui.add_dropdown("colour", COLOUR_MODES, initial_value="RGB"),
            gui.add_checkbox("overlay ground truth (sparse green)", False),
            gui.add_markdown(""),
            gui.add_image(_blank(), format="png", visible=False))
    with tabs.add_tab("Measure"):
        measure = MeasureTab(
            gui.add_checkbox("measure: the next two clicks (3D view or maps)", False),
            gui.add_button("clear the measurement"),
            gui.add_markdown("turn on *measure*, then click two points"),
            gui.add_markdown(""))
    with tabs.add_tab("Camera"):
        camera = CameraTab(
            gui.add_markdown(""),
            gui.add_dropdown("preset", tuple(PRESETS), initial_value=next(iter(PRESETS))),
            gui.add_number("horizontal field of view (deg)", 81.0, min=1.0, max=179.0, step=0.1),
            gui.add_number("fx (px)", round(KITTI_FX, 1), min=0.01, max=1e7, step=0.1),
            gui.add_number("baseline (m)", round(KITTI_BASELINE_M, 3), min=1e-6, max=1e6, step=0.001),
            gui.add_button("re-run this frame with this camera", color="blue"))
    upload = None
    if can_upload:
        with tabs.add_tab("Upload"):
            upload = UploadTab(
                gui.add_markdown(
                    "Upload a left image (PNG, JPEG, BMP, TIFF, WebP; up to 40 MB, 16 MP); first, "
                    "optionally, its right view (same size), a calibration (KITTI calib, "
                    "Middlebury calib.txt, camera.json) and ground truth (KITTI Velodyne .bin "
                    "with a KITTI calib), or type fx / baseline. Only this tab sees them"
                    + (", unless it lists shared uploads." if shared_uploads else ".")),
                gui.add_text("fx (px, optional)", ""),
                gui.add_text("baseline (m, optional)", ""),
                gui.add_upload_button("right view (optional)", mime_type="image/*"),
                gui.add_upload_button("calibration (optional)"),
                gui.add_upload_button("LiDAR ground truth (.bin, optional)"),
                gui.add_upload_button("upload image", mime_type="image/*", color="blue"),
                gui.add_markdown(""),
                gui.add_button("clear right view, calibration and LiDAR"),
                gui.add_button("clear my uploads"),
                gui.add_checkbox("list other tabs' uploads", False) if shared_uploads else None)
    with tabs.add_tab("Download"):
        download = DownloadTab({kind: gui.add_button(label) for kind, label in DOWNLOADS.items()},
                               gui.add_button("save cloud on the server (PLY)"), gui.add_markdown(""))

    window = gui.add_panel()
    with window.add_tab("Maps"):
        range_mode = gui.add_dropdown("colour range", RANGE_MODES, initial_value=RANGE_MODES[0])
        disp_cmap = gui.add_dropdown("disparity colours", DISPARITY_CMAPS, initial_value=DISPARITY_CMAPS[0])
        panels = {name: gui.add_image(_blank(), label=PANEL_LABELS[name], format="jpeg", jpeg_quality=88)
                  for name in MAP_NAMES}
        channel = gui.add_slider("disparity channel d", 0, d - 1, 1, d // 2,
                                 hint="shows P_d; magenta = pixels whose argmax is d")
        auto_contrast = gui.add_checkbox("auto-contrast P_d", True)
        slice_image = gui.add_image(_blank(), label=PANEL_LABELS["prob_slice"], format="jpeg",
                                    jpeg_quality=88)
    with window.add_tab("P(d)"):
        pixel_plot = gui.add_image(_blank(), label="P(d) of the picked pixel", format="png")
        pixel_table_md = gui.add_markdown("")
    with window.add_tab("Compare"):
        compare_a = gui.add_dropdown("left of the wipe", COMPARE_MAPS, initial_value="input")
        compare_b = gui.add_dropdown("right of the wipe", COMPARE_MAPS, initial_value="depth")
        compare_model = gui.add_dropdown("right side's checkpoint", (SAME_CHECKPOINT, *model_names),
                                         initial_value=SAME_CHECKPOINT)
        compare_layout = gui.add_dropdown("layout", COMPARE_LAYOUTS, initial_value=COMPARE_LAYOUTS[0])
        compare_pos = gui.add_slider("wipe (or drag on the image)", 0.0, 1.0, 0.01, 0.5)
        compare_image = gui.add_image(_blank(), label=PANEL_LABELS["compare"], format="jpeg",
                                      jpeg_quality=88)
    with window.add_tab("Geometry"):
        side_view = gui.add_image(_blank(), label="side view (orthographic, y-z)", format="png")
        bev_view = gui.add_image(_blank(), label="bird's-eye view (x-z, height colours)", format="png")
        error_plot = gui.add_image(_blank(), label="error by distance", format="png")
    window.dock_below(gui.main_panel)
    maps = MapsWindow(window, range_mode, disp_cmap, panels, channel, auto_contrast, slice_image,
                      pixel_plot, pixel_table_md, compare_a, compare_b, compare_model, compare_layout, compare_pos,
                      compare_image, side_view, bev_view, error_plot)
    return Controls(header, frame, view, measure, camera, upload, download, maps)
