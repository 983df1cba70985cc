"""The page around the widgets: its title, and a small script that viser lacks an API for.

viser renders trusted HTML from the server (``gui.add_html``); a failing ``<img>`` runs
the script once per tab. It (1) sets the page title, (2) keeps key presses in controls (a
focused slider, a button) from also moving the 3D camera: viser's camera listens on
``document``, so the event is stopped at ``<body>`` after the control has handled it, and
(3) writes what the mouse does on a 2D panel into a hidden "page events" text field, which
the server reads (``picking.parse_page_event``): a click "panel:LABEL@x,y/WxH#n" (a pick,
read like typed coordinates), a hover "hover:..." (the readout) and a drag on the
comparison "wipe:0.42#n" (the wipe's position). The pixel field itself only ever shows
"u, v"."""

from __future__ import annotations

import html
import json

PAGE_TITLE = "svs: depth from a single image (single view stereo matching)"
PIXEL_FIELD_LABEL = "pixel u, v"
EVENTS_FIELD_LABEL = "page events"   # hidden by the script; the server reads what it writes
HOVER_EVERY_MS = 120

_SCRIPT = """
(function () {
  if (window.__svsPage) { return; }
  window.__svsPage = true;
  var TITLE = %(title)s, PANELS = %(panels)s, FIELD = %(field)s, WIPE = %(wipe)s, n = 0,
      lastHover = 0, dragging = false;
  document.title = TITLE;
  new MutationObserver(function () { if (document.title !== TITLE) { document.title = TITLE; } })
    .observe(document.querySelector('title'), {childList: true});
  document.body.addEventListener('keydown', function (e) {
    var t = e.target;
    if (t && t !== document.body && t.tagName !== 'CANVAS') { e.stopPropagation(); }
  });
  function field() {
    var all = document.querySelectorAll('p, span, label, div');
    for (var i = 0; i < all.length; i++) {
      var el = all[i];
      if (el.childElementCount === 0 && el.textContent === FIELD) {
        var box = el;
        while (box && !box.querySelector('input')) { box = box.parentElement; }
        if (!box) { return null; }
        if (box.style.display !== 'none') { box.style.display = 'none'; }
        return box.querySelector('input');
      }
    }
    return null;
  }
  setInterval(field, 500);   // hide it as soon as it is drawn
  function send(value) {
    var input = field();
    if (!input) { return; }
    n += 1;
    var setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
    setter.call(input, value + '#' + n);
    input.dispatchEvent(new Event('input', {bubbles: true}));
  }
  function target(e) {
    var img = e.target;
    if (!img || img.tagName !== 'IMG' || !img.parentElement) { return null; }
    var lab = img.parentElement.previousElementSibling;
    var label = lab ? (lab.textContent || '') : '';
    if (PANELS.indexOf(label) < 0) { return null; }
    var r = img.getBoundingClientRect();
    if (r.width <= 0) { return null; }
    return {label: label, r: r, img: img,
            x: (e.clientX - r.left) * img.naturalWidth / r.width,
            y: (e.clientY - r.top) * img.naturalHeight / r.height};
  }
  function where(t) {
    return t.label + '@' + t.x.toFixed(1) + ',' + t.y.toFixed(1) + '/' + t.img.naturalWidth +
      'x' + t.img.naturalHeight;
  }
  function wipe(t) { send('wipe:' + Math.min(1, Math.max(0, t.x / t.img.naturalWidth)).toFixed(3)); }
  document.addEventListener('mousedown', function (e) {
    var t = target(e);
    if (t && t.label === WIPE) { dragging = true; wipe(t); e.preventDefault(); }
  }, true);
  document.addEventListener('mouseup', function () { dragging = false; }, true);
  document.addEventListener('mousemove', function (e) {
    var t = target(e), now = Date.now();
    if (!t || now - lastHover < %(every)d) { return; }
    lastHover = now;
    if (t.label === WIPE) { if (dragging && (e.buttons & 1)) { wipe(t); } return; }
    send('hover:' + where(t));
  }, true);
  document.addEventListener('click', function (e) {
    var t = target(e);
    if (!t || t.label === WIPE) { return; }
    send('panel:' + where(t));
  }, true);
})();
"""


def page_script_html(panel_labels: list[str], wipe_label: str = "") -> str:
    """The ``gui.add_html`` content that installs the page script (see the module doc)."""
    js = _SCRIPT % {"title": json.dumps(PAGE_TITLE), "panels": json.dumps(list(panel_labels)),
                    "field": json.dumps(EVENTS_FIELD_LABEL), "wipe": json.dumps(wipe_label),
                    "every": HOVER_EVERY_MS}
    return f'<img alt="" style="display:none" src="data:image/png;base64," onerror="{html.escape(js)}">'
