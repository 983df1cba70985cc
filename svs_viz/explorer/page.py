"""The page around the widgets: its title, and a small script that viser lacks an API for.

viser renders trusted HTML from the server (``gui.add_html``); a failing ``<img>`` runs
the script once per tab. It (1) sets the page title, (2) keeps key presses in controls (a
focused slider, a button) from also moving the 3D camera: viser's camera listens on
``document``, so the event is stopped at ``<body>`` after the control has handled it, and
(3) turns a click on a 2D panel into "panel:LABEL@x,y/WxH" in the pixel field, which the
server reads like typed coordinates (``picking.parse_pixel_field``)."""

from __future__ import annotations

import html
import json

PAGE_TITLE = "svs: depth from a single image (single view stereo matching)"
PIXEL_FIELD_LABEL = "pixel u, v"

_SCRIPT = """
(function () {
  if (window.__svsPage) { return; }
  window.__svsPage = true;
  var TITLE = %(title)s, PANELS = %(panels)s, FIELD = %(field)s, clicks = 0;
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
        while (el && !el.querySelector('input')) { el = el.parentElement; }
        return el ? el.querySelector('input') : null;
      }
    }
    return null;
  }
  document.addEventListener('click', function (e) {
    var img = e.target;
    if (!img || img.tagName !== 'IMG' || !img.parentElement) { return; }
    var lab = img.parentElement.previousElementSibling;
    var label = lab ? (lab.textContent || '') : '';
    if (PANELS.indexOf(label) < 0) { return; }
    var r = img.getBoundingClientRect(), input = field();
    if (!input || r.width <= 0) { return; }
    var x = (e.clientX - r.left) * img.naturalWidth / r.width;
    var y = (e.clientY - r.top) * img.naturalHeight / r.height;
    clicks += 1;
    var value = 'panel:' + label + '@' + x.toFixed(1) + ',' + y.toFixed(1) + '/' +
      img.naturalWidth + 'x' + img.naturalHeight + '#' + clicks;
    var setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
    setter.call(input, value);
    input.dispatchEvent(new Event('input', {bubbles: true}));
  }, true);
})();
"""


def page_script_html(panel_labels: list[str]) -> str:
    """The ``gui.add_html`` content that installs the page script (see the module doc)."""
    js = _SCRIPT % {"title": json.dumps(PAGE_TITLE), "panels": json.dumps(list(panel_labels)),
                    "field": json.dumps(PIXEL_FIELD_LABEL)}
    return f'<img alt="" style="display:none" src="data:image/png;base64," onerror="{html.escape(js)}">'
