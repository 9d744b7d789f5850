"""Per-page notice lines: what an action did ("wrote ...", "saved ...") is told to the page that
asked for it, and a page opened later starts with an empty line (the rest of the inspector is
shared by every open page)."""

from __future__ import annotations

import threading

import viser


class ClientNotices:
    """One markdown line per connected page, at the end of ``folder`` (a server-side folder)."""

    def __init__(self, server: viser.ViserServer, folder: viser.GuiFolderHandle):
        self._folder = folder
        self._lines: dict[int, viser.GuiMarkdownHandle] = {}
        self._lock = threading.Lock()
        server.on_client_connect(self._add)
        server.on_client_disconnect(lambda client: self._lines.pop(client.client_id, None))
        for client in list(server.get_clients().values()):
            self._add(client)

    def _add(self, client: viser.ClientHandle) -> None:
        with self._lock:  # a folder is a context for one thread at a time
            if client.client_id in self._lines:
                return
            with self._folder:
                self._lines[client.client_id] = client.gui.add_markdown("")

    def show(self, client_id: int | None, text: str) -> None:
        """Show ``text`` in that page's line; ``None`` (an action not from a page, e.g. a script) tells every page."""
        with self._lock:
            lines = list(self._lines.values()) if client_id is None else [self._lines[client_id]] if client_id in self._lines else []
        for line in lines:
            line.content = text

    def text(self, client_id: int) -> str | None:
        """What that page's line says now (None: no such page)."""
        line = self._lines.get(client_id)
        return None if line is None else line.content
