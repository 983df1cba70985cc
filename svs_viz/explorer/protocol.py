"""Guards on what a browser may send: every incoming protocol message is handled inside a
try (a hostile or garbled message costs one log line, the tab keeps working), and an upload
is refused at the first part past the size limit (its parts are dropped then, never
buffered whole).

viser has no public hook for either, so this wraps the handlers viser registered on a
connection (``_incoming_handlers``) and reads its upload buffer (``_current_file_upload_states``):
both checked against viser 1.1; a viser without them leaves the connection as it is."""

from __future__ import annotations

import functools
import inspect
import logging
from collections.abc import Callable

log = logging.getLogger("svs_viz.explorer")


def _guard(cb: Callable, what: str, client_id: int) -> Callable:
    """``cb`` (sync or async) with its exceptions logged in one line."""
    if inspect.iscoroutinefunction(cb):
        @functools.wraps(cb)
        async def guarded_async(cid, message):
            try:
                return await cb(cid, message)
            except Exception as e:  # noqa: BLE001 - a client's message must not break its tab
                log.warning("tab %s: ignored a malformed %s (%s: %s)", client_id, what,
                            type(e).__name__, str(e)[:120])
        return guarded_async

    @functools.wraps(cb)
    def guarded(cid, message):
        try:
            return cb(cid, message)
        except Exception as e:  # noqa: BLE001 - a client's message must not break its tab
            log.warning("tab %s: ignored a malformed %s (%s: %s)", client_id, what,
                        type(e).__name__, str(e)[:120])
    return guarded


def guard_handlers(connection, client_id: int) -> int:
    """Wrap every handler registered on a viser connection (``ClientHandle._websock_connection``
    or the server's); returns how many were wrapped."""
    handlers = getattr(connection, "_incoming_handlers", None)
    if not isinstance(handlers, dict):
        return 0
    n = 0
    for cls, cbs in list(handlers.items()):
        handlers[cls] = [cb if getattr(cb, "_svs_guarded", False) else _mark(_guard(cb, cls.__name__, client_id))
                         for cb in cbs]
        n += len(cbs)
    return n


def _mark(cb: Callable) -> Callable:
    cb._svs_guarded = True
    return cb


def limit_uploads(client, max_bytes: int, refused: Callable[[str, int], None]) -> bool:
    """Refuse a tab's upload whose declared size, or whose bytes received so far, pass
    ``max_bytes``: the transfer is dropped (its parts freed) at that part and
    ``refused(file name, bytes)`` is called once. False when viser lacks the hooks."""
    from viser import _messages

    conn = getattr(client, "_websock_connection", None)
    handlers = getattr(conn, "_incoming_handlers", None)
    states = getattr(client.gui, "_current_file_upload_states", None)
    if not isinstance(handlers, dict) or not isinstance(states, dict):
        return False
    start_cls, part_cls = _messages.FileTransferStartUpload, _messages.FileTransferPart

    def start(inner):
        def on_start(cid, message):
            if int(message.size_bytes) > max_bytes:
                refused(str(message.filename), int(message.size_bytes))
                return None
            return inner(cid, message)
        return _mark(on_start)

    def part(inner):
        def on_part(cid, message):
            state = states.get(message.transfer_uuid)
            if state is not None and state["transferred_bytes"] + len(message.content) > max_bytes:
                states.pop(message.transfer_uuid, None)
                refused(str(state["filename"]), state["transferred_bytes"] + len(message.content))
                return None
            return inner(cid, message)
        return _mark(on_part)

    cid = getattr(client, "client_id", -1)
    handlers[start_cls] = [start(_guard(cb, start_cls.__name__, cid)) for cb in handlers.get(start_cls, [])]
    handlers[part_cls] = [part(_guard(cb, part_cls.__name__, cid)) for cb in handlers.get(part_cls, [])]
    return True
