"""Start the console against a motion service (in this process or another one)."""

from __future__ import annotations

from app.console.access import AccessConfig, ConsoleAccess
from app.console.console import ConsoleOptions, OperatorConsole
from app.console.service_client import ServiceClient, TelemetryFeed


def start_console(service_url: str, token: str, options: ConsoleOptions | None = None,
                  access: AccessConfig | None = None) -> OperatorConsole:
    """Connect to the service at ``service_url`` (``http://host:port``) and start the console.

    Args:
        access: Who may log in (default: a fresh login token, in ``console.login_url``).

    Raises:
        app.console.service_client.ConsoleServiceError: the service is not reachable.
        app.console.viser_guard.ViserHookMissing: the access check cannot be installed.
    """
    options = options or ConsoleOptions()
    service = ServiceClient(service_url, token, client_name="console")
    ws_url = service.base_url.replace("http://", "ws://").replace("https://", "wss://")
    feed = TelemetryFeed(f"{ws_url}/api/telemetry", client_name="console", token=token)
    guard = ConsoleAccess(access, options.host) if access is not None else None
    console = OperatorConsole(service, feed, options, access=guard)
    try:
        console.start()
    except Exception:
        console.close()
        raise
    return console
