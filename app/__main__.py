"""``python -m app``: run the motion service (uvicorn) and the operator console (viser).

The console is on by default (``--no-console`` for the service alone); it binds
``--console-host`` (default 127.0.0.1) port ``--console-port`` (default 8080; viser takes the
next free one if that is busy, and the address is printed with its login token).

Flags override the environment (MANDIBLE_HOST, MANDIBLE_PORT, MANDIBLE_BRIDGE,
MANDIBLE_CAN_INTERFACE, MANDIBLE_CAN_CHANNEL, MANDIBLE_BRIDGE_CONFIG, MANDIBLE_DATA_DIR,
MANDIBLE_TOKEN, MANDIBLE_TOKEN_FILE, MANDIBLE_TOKENS_FILE, MANDIBLE_LEASE_TIMEOUT_S,
MANDIBLE_TELEMETRY_HZ, MANDIBLE_PLAN_WORKERS, MANDIBLE_CONSOLE_TOKEN,
MANDIBLE_CONSOLE_TOKEN_FILE, MANDIBLE_ALLOWED_HOSTS, MANDIBLE_ALLOWED_ORIGINS,
MANDIBLE_LOG_LEVEL), which
overrides the defaults.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pydantic import ValidationError

from app.core.config import Settings
from app.core.logs import LEVELS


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
    parser.add_argument("--data-dir", type=Path,
                        help="directory of the audit log and the keep-out zones (default "
                        "$XDG_DATA_HOME/mandible-robot, else ~/.local/share/mandible-robot)")
    parser.add_argument("--igtl-port", type=int,
                        help="serve OpenIGTLink on this port (off by default; 18944 is the "
                        "usual one): targets and fiducials in, tool poses and state out")
    parser.add_argument("--igtl-host", help="interface of the OpenIGTLink server (default "
                        "127.0.0.1)")
    parser.add_argument("--igtl-rate-hz", type=float,
                        help="tool poses sent per second over OpenIGTLink (default 20)")
    parser.add_argument("--log-level", choices=LEVELS,
                        help="log level of every process of the service (default info)")
    parser.add_argument("--token-file", type=Path, help="file holding the bearer token")
    parser.add_argument("--tokens-file", type=Path,
                        help="file of named tokens, '<name> <token>' per line (audit identity)")
    parser.add_argument("--lease-timeout-s", type=float,
                        help="operator-presence lease timeout [s] (default 0.6)")
    parser.add_argument("--telemetry-hz", type=float,
                        help="telemetry joint-state rate [Hz] (default 60)")
    parser.add_argument("--plan-workers", type=int,
                        help="planning worker processes (default 2); a plan request while "
                        "all are busy gets 503 with Retry-After")
    parser.add_argument("--calibration-margin-mm", type=float,
                        help="robot and registration error every plan's tracking envelope "
                        "allows for [mm] (default 2)")
    parser.add_argument("--no-console", action="store_true",
                        help="serve the API only, without the operator console")
    parser.add_argument("--console-host", default="127.0.0.1",
                        help="interface of the console (default 127.0.0.1)")
    parser.add_argument("--console-port", type=int, default=8080,
                        help="port of the console (default 8080)")
    parser.add_argument("--console-token",
                        help="login token of the console (at least 16 characters; prefer "
                        "MANDIBLE_CONSOLE_TOKEN or --console-token-file: a flag shows in ps). "
                        "Default: generated and printed once in the console's address, "
                        "unless --tokens-file names the operators")
    parser.add_argument("--console-token-file", type=Path,
                        help="file holding the console's login token (first line)")
    parser.add_argument("--allowed-hosts",
                        help="comma-separated host names both ports answer besides "
                        "127.0.0.1, localhost and [::1] ('name' or 'name:port')")
    parser.add_argument("--allowed-origins",
                        help="comma-separated origins (http(s)://host[:port]) whose pages may "
                        "open a WebSocket to either port besides the console's own")
    parser.add_argument("--control-handover-s", type=float, default=10.0,
                        help="a request for control passes when the holder's browser has "
                        "been gone this long [s] (default 10)")
    parser.add_argument("--plans-dir", type=Path,
                        help="directory of surgical plan files the Procedure tab offers besides "
                        "the examples (default <data dir>/plans)")
    parser.add_argument("--fre-max-rms-mm", type=float, default=2.0,
                        help="the Procedure tab refuses a plan whose fiducial registration "
                        "error is above this RMS [mm] (default 2.0)")
    parser.add_argument("--fre-max-mm", type=float, default=3.0,
                        help="... or above this at any one fiducial [mm] (default 3.0)")
    args = parser.parse_args(argv)
    console_args = ("no_console", "console_host", "console_port", "control_handover_s",
                    "plans_dir", "fre_max_rms_mm", "fre_max_mm")
    overrides = {k: v for k, v in vars(args).items() if v is not None and k not in console_args}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        lines = [f"  {'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors()]
        parser.exit(2, "python -m app: invalid settings\n" + "\n".join(lines) + "\n")
    if not 0 <= args.console_port <= 65535:
        parser.exit(2, f"python -m app: --console-port {args.console_port} is not a port\n")
    if not 0.5 <= args.control_handover_s <= 3600.0:
        parser.exit(2, "python -m app: --control-handover-s must be between 0.5 and 3600\n")
    for flag, v in (("--fre-max-rms-mm", args.fre_max_rms_mm),
                    ("--fre-max-mm", args.fre_max_mm)):
        if not 0.0 < v <= 20.0:  # also refuses NaN
            parser.exit(2, f"python -m app: {flag} must be above 0 and at most 20 mm\n")
    # Imported after the flags are checked: the launcher pulls in the whole stack.
    from app.console.console import ConsoleOptions
    from app.launcher import StartupFailed, run
    from robot_description.registration import RegistrationLimits

    console = None if args.no_console else ConsoleOptions(
        host=args.console_host, port=args.console_port,
        handover_after_s=args.control_handover_s,
        plans_dir=args.plans_dir or settings.data_dir / "plans",
        registration=RegistrationLimits(max_rms_mm=args.fre_max_rms_mm,
                                        max_fiducial_mm=args.fre_max_mm))
    try:
        run(settings, console)
    except StartupFailed as exc:
        print(f"python -m app: {exc}", file=sys.stderr)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
