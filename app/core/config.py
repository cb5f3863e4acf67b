"""Settings of the motion service, from CLI flags, environment variables (MANDIBLE_*) and defaults.

Read them through :func:`get_settings` (cached), so tests can override the dependency.
"""

from __future__ import annotations

import os
import secrets
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from app.core.access import AccessConfigError, HostPolicy
from app.core.logs import LogLevel

if TYPE_CHECKING:
    from app.server import ServerLimits


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/mandible-robot`` (default ``~/.local/share/mandible-robot``): the
    audit log and the zones live outside the source tree, whatever the working directory."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "mandible-robot"


class Settings(BaseSettings):
    """Typed service settings; every field can be set as ``MANDIBLE_<FIELD>`` in the environment.

    Attributes:
        host: Interface to bind (default loopback only).
        port: TCP port, 1-65535.
        bridge: Robot bridge kind: ``"sim"`` (the simulated robot, default) or ``"canopen"``
            (CiA 402 drives over CANopen, app.bridge.canopen).
        can_interface: python-can interface of the CANopen bridge, e.g. ``"socketcan"``;
            ``"virtual"`` runs simulated drives in-process on python-can's virtual bus (demo).
        can_channel: CAN channel of the CANopen bridge, e.g. ``"can0"``.
        bridge_config: Drive configuration (TOML) of the CANopen bridge; None: the shipped
            app/bridge/canopen/drives.toml.
        data_dir: Directory of the audit log (``audit.sqlite3``) and the keep-out zones;
            default :func:`default_data_dir`, outside the source tree.
        log_level: Level of every process's log (app.core.logs).
        igtl_port: OpenIGTLink server port (app.igtl); None: off (the default).
        igtl_host: Its interface (loopback unless configured).
        igtl_rate_hz: Tool poses and state it sends per second.
        token: Bearer token of the command endpoints (``MANDIBLE_TOKEN``).
        token_file: File holding the token (first line), used when ``token`` is not set.
        tokens_file: Optional file of named tokens (app.core.tokens), one per person or
            device; a command with one is audit-logged under its name.
        preset: Joint state the simulated robot starts in (robot_description.presets).
        title: API title shown on /docs.
        lease_timeout_s: Operator-presence (dead-man) lease of an execution [s]: the commanding
            client renews it (about every 200 ms); when no renewal arrives for this long the
            motion comes to a controlled stop.
        telemetry_hz: Rate of the joint-state messages on the /api/telemetry WebSocket [Hz].
        plan_workers: Planning worker processes (app.service.planning); a plan request
            while all are busy gets 503 with Retry-After.
        service_heartbeat_timeout_s: A motion whose service has not beaten its heartbeat
            to the control process for this long comes to a controlled stop [s].
        front_door: Accept connections in a front door process that answers stop and e-stop
            itself and hands every other request to the service (app.gateway); default on.
        control_mode: ``"process"`` (default): the bridge, stop path and lease watchdog run in
            their own process (app.control); ``"thread"``: the same in a thread of the service
            (only for tests that must reach the simulated drives themselves).
        max_body_bytes: Largest accepted request body [bytes]; a larger one is refused with 413
            before it is read (commands are small JSON documents).
        header_timeout_s: Time a client has to send a complete request head, counted from
            when the server starts waiting for it (connection accepted, or previous response
            sent) [s]; the body then gets as long again. Slower connections are closed.
        keep_alive_timeout_s: Idle time after a response before a keep-alive connection is
            closed [s]; at most ``header_timeout_s`` (the head deadline runs meanwhile).
        service_nice: The service process's nice value (negative: ahead of ordinary
            processes; needs root or CAP_SYS_NICE, else left as it is).
        sim_following_error_deg: The simulated bridge's following-error window of the
            revolute joints [deg] (the tracking envelope grows with it).
        sim_following_error_lift_mm: ... of the lift joints [mm].
        calibration_margin_mm: Robot and registration error every plan's tracking envelope
            allows for [mm] (app.service.envelope).
        worker_threads: Threads serving the ordinary (non-async) routes: reads, plan requests,
            approvals (the stop path has its own).
        switch_interval_s: The service process's interpreter switch interval [s]
            (sys.setswitchinterval): how long a busy thread may keep the event loop, which
            serves the stop path, waiting.
        telemetry_frame_budget_hz: Joint-state frames per second over all telemetry clients
            (each gets ``telemetry_hz`` while that fits, proportionally less beyond): 200
            clients at 60 Hz; beyond, the service's loop keeps time for reads, plans and
            renewals (stops do not depend on it: the front door serves them).
        max_telemetry_clients: Most telemetry WebSockets at once; a handshake beyond it is
            refused (403), so watchers can never take the connections commands need.
        max_connections: Most open connections (HTTP and WebSocket), in the service and again
            in the front door: beyond it the service closes a new connection at once, before
            a byte is read; the front door closes the one waiting longest for its request.
        console_token: Login token of the operator console (``MANDIBLE_CONSOLE_TOKEN``); the
            printed console address carries it.
        console_token_file: File holding the console's login token (first line), used when
            ``console_token`` is not set. With neither, a token is generated, unless a
            ``tokens_file`` names the operators (then only their own tokens log in).
        allowed_hosts: Host names besides 127.0.0.1, localhost and [::1] that both ports
            answer (``name`` with the port's own port, or ``name:port``); comma-separated
            in the environment.
        allowed_origins: Origins besides the console's own (``http(s)://host[:port]``)
            whose pages may open a WebSocket to either port; comma-separated in the
            environment.
    """

    model_config = SettingsConfigDict(env_prefix="MANDIBLE_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    bridge: Literal["sim", "canopen"] = "sim"
    can_interface: str = "socketcan"
    can_channel: str = "can0"
    bridge_config: Path | None = None
    data_dir: Path = Field(default_factory=lambda: default_data_dir())
    log_level: LogLevel = "info"
    igtl_port: int | None = Field(None, ge=0, le=65535)
    igtl_host: str = "127.0.0.1"
    igtl_rate_hz: float = Field(20.0, ge=1.0, le=100.0)
    token: SecretStr | None = None
    token_file: Path | None = None
    tokens_file: Path | None = None
    preset: str = "paper_v_a"
    title: str = "Mandible robot motion service"
    lease_timeout_s: float = Field(0.6, gt=0.05, le=3600.0)
    telemetry_hz: float = Field(60.0, ge=50.0, le=200.0)
    plan_workers: int = Field(2, ge=1, le=16)
    control_mode: Literal["process", "thread"] = "process"
    front_door: bool = True
    service_heartbeat_timeout_s: float = Field(0.5, gt=0.05, le=60.0)
    max_body_bytes: int = Field(65536, ge=1024, le=16 * 1024 * 1024)
    header_timeout_s: float = Field(5.0, gt=0.0, le=300.0)
    keep_alive_timeout_s: float = Field(5.0, gt=0.0, le=300.0)
    max_connections: int = Field(1000, ge=4, le=10000)
    max_telemetry_clients: int = Field(300, ge=1, le=10000)
    telemetry_frame_budget_hz: float = Field(12000.0, ge=100.0, le=100000.0)
    switch_interval_s: float = Field(0.0005, ge=0.0001, le=0.1)
    worker_threads: int = Field(8, ge=2, le=200)
    calibration_margin_mm: float = Field(2.0, ge=0.0, le=50.0)
    sim_following_error_deg: float = Field(0.1, gt=0.0, le=5.0)
    sim_following_error_lift_mm: float = Field(0.2, gt=0.0, le=10.0)
    service_nice: int = Field(-5, ge=-20, le=19)
    console_token: SecretStr | None = None
    console_token_file: Path | None = None
    allowed_hosts: Annotated[tuple[str, ...], NoDecode] = ()
    allowed_origins: Annotated[tuple[str, ...], NoDecode] = ()

    @field_validator("token", "console_token")
    @classmethod
    def _token_not_blank(cls, v: SecretStr | None) -> SecretStr | None:
        if v is not None and not v.get_secret_value().strip():
            return None
        return v

    @model_validator(mode="after")
    def _keep_alive_within_header_timeout(self) -> Settings:
        if self.keep_alive_timeout_s > self.header_timeout_s:
            raise ValueError(f"keep_alive_timeout_s ({self.keep_alive_timeout_s} s) must not "
                             f"exceed header_timeout_s ({self.header_timeout_s} s): the request "
                             f"head deadline would close idle connections first")
        return self

    def limits(self) -> ServerLimits:
        """The server limits (app.server.ServerLimits) these settings ask for."""
        from app.server import ServerLimits  # here: app.server imports the API, which imports us

        return ServerLimits(max_body_bytes=self.max_body_bytes,
                            header_timeout_s=self.header_timeout_s,
                            keep_alive_timeout_s=self.keep_alive_timeout_s,
                            max_connections=self.max_connections)

    @field_validator("console_token")
    @classmethod
    def _console_token_long(cls, v: SecretStr | None) -> SecretStr | None:
        if v is not None and len(v.get_secret_value().strip()) < 16:
            raise ValueError("the console's login token must be at least 16 characters")
        return v

    @field_validator("allowed_hosts", "allowed_origins", mode="before")
    @classmethod
    def _split_list(cls, v: Any) -> Any:
        if isinstance(v, str):  # the environment and the flags: comma-separated
            return tuple(x.strip() for x in v.split(",") if x.strip())
        return v

    @field_validator("allowed_hosts")
    @classmethod
    def _valid_hosts(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        try:
            HostPolicy.build("127.0.0.1", hosts=v)
        except AccessConfigError as exc:
            raise ValueError(str(exc)) from None
        return v

    @field_validator("allowed_origins")
    @classmethod
    def _valid_origins(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        try:
            HostPolicy.build("127.0.0.1", origins=v)
        except AccessConfigError as exc:
            raise ValueError(str(exc)) from None
        return v


def resolve_token(settings: Settings) -> tuple[str, bool]:
    """The bearer token, and True when it was generated because none was configured.

    Order: ``settings.token``, then the first line of ``settings.token_file``, else a fresh
    random token (the caller prints it once).

    Raises:
        ValueError: the token file is missing or empty.
    """
    if settings.token is not None:
        return settings.token.get_secret_value().strip(), False
    if settings.token_file is not None:
        try:
            text = settings.token_file.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ValueError(f"cannot read token file {settings.token_file}: {exc}") from exc
        if not text:
            raise ValueError(f"token file {settings.token_file} is empty")
        return text.splitlines()[0].strip(), False
    return secrets.token_urlsafe(32), True


def resolve_console_token(settings: Settings, named_operators: bool) -> tuple[str | None, bool]:
    """The console's login token and True when it was generated.

    Order: ``settings.console_token``, the first line of ``settings.console_token_file``,
    else a fresh random token, unless ``named_operators`` (a tokens file names who may log
    in): then None, and only the named tokens open the console.

    Raises:
        ValueError: the token file is missing or empty.
    """
    if settings.console_token is not None:
        return settings.console_token.get_secret_value().strip(), False
    if settings.console_token_file is not None:
        path = settings.console_token_file
        try:
            text = path.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read console token file {path}: {exc}") from exc
        if not text:
            raise ValueError(f"console token file {path} is empty")
        return text.splitlines()[0].strip(), False
    if named_operators:
        return None, False
    return secrets.token_urlsafe(32), True


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (environment read once)."""
    return Settings()
