"""A TCP proxy for the browser tests that can drop the network silently.

``freeze()`` keeps every connection open but stops forwarding in both directions, as a pulled
cable or a hung switch does: no FIN, no RST, just silence. Only the console's WebSocket pings
can notice that.
"""

from __future__ import annotations

import socket
import threading


class FreezableProxy:
    """Forwards 127.0.0.1:<port> to ``target_port`` until frozen."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._listener.getsockname()[1]
        self._frozen = threading.Event()
        self._closed = threading.Event()
        self._sockets: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def freeze(self) -> None:
        """Stop forwarding (connections stay open)."""
        self._frozen.set()

    def close(self) -> None:
        """Close the listener and every connection."""
        self._closed.set()
        self._listener.close()
        for s in self._sockets:
            try:
                s.close()
            except OSError:
                pass

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            self._sockets += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        while not self._closed.is_set():
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:
                return
            if self._frozen.is_set():
                continue  # swallowed: the peer hears nothing, and the socket stays open
            try:
                dst.sendall(data)
            except OSError:
                return
