"""Holding brakes (issue 14, defect 9): the lifts J1 are vertical; before a drive's power stage
goes off its brake must be set and given its engage time, or the lift drops. The drives do it
themselves (0x2100, brake engage delay, written at commissioning); the simulated lifts fall
under gravity while neither power stage nor brake holds them."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import Rig, fresh_channel, smooth_move, wait_for, write_test_config

from app.bridge.canopen import CanopenBridge, SimulatedDriveBus, load_config
from app.bridge.canopen.cia402 import State

LIFT = "middle_j1_lift"
BRAKE_TIME = 0.05  # [s] the simulated brakes' mechanical engage time (SimulatedDriveBus)
LOOSE = {"following_error_deg = 0.1": "following_error_deg = 2.0",
         "following_error = 0.0002": "following_error = 0.002"}


def _rig(directory: Path, extra: dict[str, str]) -> Iterator[Rig]:
    config = load_config(write_test_config(directory, {**LOOSE, **extra}))
    channel = fresh_channel("brake")
    drives = SimulatedDriveBus(config, channel, brake_time=BRAKE_TIME)
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    bridge.connect()
    try:
        yield Rig(bridge, drives, config)
    finally:
        bridge.close()


@pytest.fixture
def braked(tmp_path: Path) -> Iterator[Rig]:
    """The shipped brake settings (engage delay 150 ms against a 50 ms brake)."""
    yield from _rig(tmp_path, {})


@pytest.fixture
def short_delay(tmp_path: Path) -> Iterator[Rig]:
    """A misconfigured lift: an engage delay of 1 ms, shorter than the brake needs."""
    yield from _rig(tmp_path, {"brake_engage_ms = 150": "brake_engage_ms = 1"})


def _estop_moving_lift(rig: Rig) -> tuple[float, float]:
    """Move the middle lift up, e-stop it at speed and wait until every drive is off; returns
    the lift's position [counts] when its power stage went off and a moment later."""
    sim = rig.drives.drive(LIFT)
    d = rig.config.drive(LIFT)
    q0 = rig.bridge.read_state().positions[LIFT]
    t, q = smooth_move(q0, q0 + 0.06, v=d.velocity, a=d.acceleration)
    rig.bridge.execute(t, q[:, None], [LIFT])
    assert wait_for(lambda: (p := rig.bridge.progress()) is not None and p.t >= t[-1] / 2,
                    10.0)
    assert sim.snapshot().velocity > 0.2 * d.velocity * abs(d.scale)  # moving up
    rig.bridge.estop()
    assert wait_for(lambda: {x.snapshot().state for x in rig.drives.drives.values()}
                    == {State.SWITCH_ON_DISABLED}, 10.0)
    off = [e for e in sim.brake_log() if e[0] == "power_off"][-1]
    # The brake holds (or the lift has fallen) some time after its power stage went off.
    assert wait_for(lambda: sim.brake_holding(), 5.0)
    return off[2], sim.snapshot().position


def test_estop_of_a_moving_lift_sets_the_brake_before_the_power_stage_goes_off(
        braked: Rig) -> None:
    sim = braked.drives.drive(LIFT)
    at_off, later = _estop_moving_lift(braked)
    log = sim.brake_log()
    kinds = [k for k, _, _ in log]
    # The e-stop's sequence on the lift: brake released at the enable, then brake output set,
    # the axis held for the engage delay, and only then the power stage off.
    assert kinds[-2:] == ["brake_set", "power_off"], log
    (_, t_set, _), (_, t_off, _) = log[-2:]
    assert t_off - t_set >= braked.config.drive(LIFT).brake_engage_time - 0.03  # tick: 20 ms
    assert t_off - t_set > BRAKE_TIME  # the brake held before the power stage went off
    assert abs(later - at_off) < 1.0  # [counts] = 1 um: no drop
    # Commissioning wrote the delay and read it back.
    report = braked.bridge.commissioning_report()
    assert report is not None
    lift = next(e for e in report.drives if e.joint == LIFT)
    objs = {(c.index, c.subindex): c for c in lift.objects}
    assert objs[(0x2100, 1)].read_back == 1 and objs[(0x2100, 2)].read_back == 150


def test_a_lift_whose_power_stage_goes_off_before_its_brake_holds_drops(
        short_delay: Rig) -> None:
    # The simulation's own check: with the power stage off first, the lift falls until the
    # brake holds (here about 49 ms of free fall: about 12 mm), so a wrong order is seen.
    at_off, later = _estop_moving_lift(short_delay)
    assert at_off - later > 1000.0  # [counts] > 1 mm down
