"""``python -m app``: run the motion service with uvicorn.

Flags override the environment (MANDIBLE_HOST, MANDIBLE_PORT, MANDIBLE_BRIDGE,
MANDIBLE_CAN_INTERFACE, MANDIBLE_CAN_CHANNEL, MANDIBLE_BRIDGE_CONFIG, MANDIBLE_DATA_DIR,
MANDIBLE_TOKEN, MANDIBLE_TOKEN_FILE, MANDIBLE_LEASE_TIMEOUT_S,
MANDIBLE_TELEMETRY_HZ), which overrides the defaults.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import uvicorn

from app.core.config import Settings
from app.main import create_app


def main(argv: list[str] | None = None) -> None:
    """Parse the flags and serve until interrupted."""
    parser = argparse.ArgumentParser(prog="python -m app", description=__doc__)
    parser.add_argument("--host", help="interface to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default 8000)")
    parser.add_argument("--bridge", choices=["sim", "canopen"],
                        help="robot bridge kind (default sim)")
    parser.add_argument("--can-interface",
                        help="python-can interface of the canopen bridge (default socketcan; "
                        "'virtual' starts simulated drives in-process)")
    parser.add_argument("--can-channel", help="CAN channel of the canopen bridge (default can0)")
    parser.add_argument("--bridge-config", type=Path,
                        help="drive configuration TOML of the canopen bridge "
                        "(default: app/bridge/canopen/drives.toml)")
    parser.add_argument("--data-dir", type=Path, help="directory of the audit log")
    parser.add_argument("--token-file", type=Path, help="file holding the bearer token")
    parser.add_argument("--lease-timeout-s", type=float,
                        help="operator-presence lease timeout [s] (default 0.6)")
    parser.add_argument("--telemetry-hz", type=float,
                        help="telemetry joint-state rate [Hz] (default 60)")
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    settings = Settings(**overrides)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port,
                log_level="info")


if __name__ == "__main__":
    main()
