"""BridgeSpec: a picklable description of the robot bridge the control process builds."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from app.bridge.streaming import StreamingBridge


@dataclass(frozen=True)
class BridgeSpec:
    """Which bridge to build, and how.

    Attributes:
        kind: ``"sim"`` (the simulated robot) or ``"canopen"`` (CiA 402 drives).
        initial_positions: Full joint name -> start position of the simulated robot (and of
            the simulated drives) [m or rad].
        can_interface: python-can interface of the CANopen bridge (``"virtual"``: simulated
            drives on the virtual bus, started with the bridge).
        can_channel: CAN channel.
        bridge_config: Drive configuration TOML (None: the shipped one).
        sim_following_error: The simulator's following-error windows (revolute [rad], lift
            [m]); None: SimOptions' defaults.
        data_dir: The service's data directory: the CANopen bridge keeps the last known joint
            positions there and checks the start-up against them (not for the in-process
            simulated drives of ``can_interface = "virtual"``, which start afresh each time).
            None: not checked.
    """

    kind: Literal["sim", "canopen"] = "sim"
    initial_positions: Mapping[str, float] = field(default_factory=dict)
    can_interface: str = "socketcan"
    can_channel: str = "can0"
    bridge_config: Path | None = None
    sim_following_error: tuple[float, float] | None = None
    data_dir: Path | None = None


def make_bridge(spec: BridgeSpec) -> StreamingBridge:
    """The (unconnected) bridge ``spec`` describes."""
    from robot_description.parameters import load_parameters

    params = load_parameters()
    initial = dict(spec.initial_positions)
    if spec.kind == "canopen":
        # Imported here: python-can and canopen are only needed for the hardware bridge.
        from app.bridge.canopen import (
            CanopenBridge,
            PositionStore,
            SimulatedDriveBus,
            load_config,
        )

        config = load_config(spec.bridge_config, params)
        drives = None
        store = None
        if spec.can_interface == "virtual":
            # No hardware can be on an in-process virtual bus: start simulated drives there
            # (at the preset's joint positions), owned and stopped by the bridge.
            drives = SimulatedDriveBus(config, spec.can_channel, "virtual", initial)
        elif spec.data_dir is not None:
            store = PositionStore(spec.data_dir)
        return CanopenBridge(config, spec.can_interface, spec.can_channel,
                             simulated_drives=drives, positions=store)
    if spec.kind != "sim":
        raise ValueError(f"unknown bridge kind {spec.kind!r}; valid: 'sim', 'canopen'")
    from app.bridge.sim import SimOptions, SimulatedBridge

    windows = {}
    if spec.sim_following_error is not None:
        windows = {"following_error_revolute": spec.sim_following_error[0],
                   "following_error_prismatic": spec.sim_following_error[1]}
    return SimulatedBridge(params, SimOptions(initial_positions=initial, **windows))
