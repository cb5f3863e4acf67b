"""The real server for integration tests (app.testing.live_server, shared with the benchmarks
and the examples)."""

from app.testing.live_server import Server, free_port

__all__ = ["Server", "free_port"]
