"""The one decoder of ArduPilot's waypoint parameters (both namings) and the parameter exchange, against
vehicle-sim's own parameter handling over an in-memory MAVLink link with loss (no sockets, fake clock)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from memlink import Link

from mission.vehicle import VehicleLimits
from utm_gcs.protocol import MavCodec
from utm_gcs.protocol.errors import ParamError, ParamRefused, ParamTimeout, ParamUnknown
from utm_gcs.protocol.vehicle_params import (NAMINGS, RENAMES, ParamExchange, VehicleParams, limit_names,
                                             naming_of, translate)
from vehicle_sim import SimConfig, Simulation, VehicleConfig
from vehicle_sim.params import ParamStore

BOTH = [tuple(limit_names(n)[k] for n in NAMINGS) for k in range(4)]  # each limit by both names
_READER = MavCodec(255, 190)


class SimVehicle:
    """vehicle-sim's autopilot as the vehicle role of a memlink Link (its own parameter code answers)."""

    own_system = 1

    def __init__(self, naming: str) -> None:
        self.sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0, naming=naming)))
        self.params = self.sim.vehicle(1).params

    def receive(self, msg: Any, now: float) -> None:
        self.sim.deliver(0, [msg])

    def pop_outgoing(self) -> list[Any]:
        return [m for _, d in self.sim.pop_datagrams() for m in _READER.decode(d)
                if m.get_type() in ("PARAM_VALUE", "PARAM_ERROR")]

    def next_deadline(self) -> None:
        return None

    def handle_timeout(self, now: float) -> None:
        pass


def _exchange(naming: str, groups: Any = BOTH, *, drop: float = 0.0, seed: int = 0, set_values: Any = (),
              **kw: Any) -> tuple[ParamExchange, Link]:
    vehicle = SimVehicle(naming)
    for name, value in set_values:
        assert vehicle.params.set_exposed(name, value) is True
    ex = ParamExchange(1, 1, groups, **kw)
    link = Link(ex, vehicle, rng=np.random.default_rng(seed), drop=drop, tick_s=0.05)
    ex.start(link.now)
    link.run(until_s=60.0)
    return ex, link


@pytest.mark.parametrize(("naming", "tuned"), [
    ("classic", (("WPNAV_SPEED", 450.0), ("WPNAV_ACCEL", 120.0), ("WPNAV_JERK", 3.0), ("WPNAV_RADIUS", 150.0))),
    ("2026", (("WP_SPD", 4.5), ("WP_ACC", 1.2), ("WP_JERK", 3.0), ("WP_RADIUS_M", 1.5))),
])
def test_both_namings_read_and_decode_to_the_same_si_limits(naming: str, tuned: Any) -> None:
    """Asked by both names at once, the vehicle answers PARAM_VALUE for its own and PARAM_ERROR for the
    others: the read ends on the first round trip (no resend, no waiting out a timeout), and the one
    decoder gives the same SI limits from either naming."""
    ex, link = _exchange(naming, set_values=tuned)
    assert ex.error is None and ex.unknown == []
    assert ex.requests == 8 and link.now < ex.resend_s  # one round: nothing asked twice
    assert sorted(ex.values) == sorted(limit_names(naming))
    assert [t for s, t in link.log if s == "vehicle"].count("PARAM_ERROR") == 4  # the other naming's names
    decoded = VehicleParams.decode(ex.values)
    assert decoded.naming == naming
    lim = decoded.limits  # float32 on the wire
    assert (lim.speed_m_s, lim.accel_m_s2, lim.jerk_m_s3, lim.radius_m) == pytest.approx((4.5, 1.2, 3.0, 1.5), rel=1e-6)
    assert decoded.nav.speed_m_s == 4.5 and decoded.nav.radius_m == 1.5
    text = decoded.describe(("speed_m_s", "accel_m_s2", "radius_m"))
    assert text == ("WPNAV_SPEED 450 cm/s, WPNAV_ACCEL 120 cm/s², WPNAV_RADIUS 150 cm" if naming == "classic"
                    else "WP_SPD 4.5 m/s, WP_ACC 1.2 m/s², WP_RADIUS_M 1.5 m")


def test_the_decoder_applies_ardupilots_floors_and_defaults() -> None:
    d = VehicleParams.decode
    assert d({}).limits == VehicleLimits() and d({}).naming == "classic"
    floored = d({"WPNAV_SPEED": 0.0, "WPNAV_RADIUS": 0.0}).limits
    assert (floored.speed_m_s, floored.radius_m) == (0.1, 0.05)  # WPNAV_WP_SPEED_MIN, WPNAV_WP_RADIUS_MIN
    floored = d({"WP_SPD": 0.01, "WP_RADIUS_M": 0.0}).limits
    assert (floored.speed_m_s, floored.radius_m) == (0.1, 0.05)  # the same floors in SI
    no_acc = d({"WP_SPD": 4.0})  # a 2026 vehicle that answered only WP_SPD: defaults, no KeyError
    assert no_acc.naming == "2026" and no_acc.limits == VehicleLimits(speed_m_s=4.0)
    assert d({"WPNAV_ACCEL": 0.0, "WPNAV_JERK": 0.0}).limits.accel_m_s2 == 2.5  # non-positive: the default
    assert d({"WP_ACC": 1.5, "WP_JERK": 0.0}).limits.jerk_m_s3 == 1.5  # no jerk: the acceleration
    assert d({"WP_SPD": 4.5, "WPNAV_SPEED": 900.0}).limits.speed_m_s == 4.5  # the 2026 names win
    with pytest.raises(ParamError, match="WP_ACC must be a finite number"):
        d({"WP_SPD": 4.0, "WP_ACC": float("nan")})


def test_translate_agrees_with_the_simulators_own_rename_table() -> None:
    """Two tables written apart (the ground station's and the simulator's) must agree on every rename
    they both know, names and scales; and translation goes both ways."""
    sim = {spec.name: (spec.new_name, spec.scale) for spec in ParamStore()._specs if spec.new_name}
    shared = set(RENAMES) & set(sim)
    assert {"WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_JERK", "WPNAV_RADIUS", "ANGLE_MAX", "RTL_ALT"} <= shared
    for classic in shared:
        assert RENAMES[classic] == sim[classic], classic
        new, scale = RENAMES[classic]
        assert naming_of(classic) == "classic" and naming_of(new) == "2026"
        assert translate(classic, 250.0, "2026") == (new, 250.0 / scale)
        assert translate(new, 2.5, "classic") == (classic, 2.5 * scale)
        assert translate(classic, 250.0, "classic") == (classic, 250.0)
    assert translate("FS_GCS_ENABLE", 1.0, "2026") == ("FS_GCS_ENABLE", 1.0) and naming_of("FS_GCS_ENABLE") is None
    with pytest.raises(ValueError, match="naming"):
        translate("WPNAV_SPEED", 1.0, "4.6")


def test_a_read_holds_through_30_percent_loss_each_way() -> None:
    """Issue 18 item 2: at 30 % loss each way every read of the four limits completes (resent every
    0.5 s until its 10 s deadline); the same reads allowed only their first round mostly fail, so
    the loss is real and it is the resending that carries them."""
    runs, one_round_failures, resent = 200, 0, 0
    for seed in range(runs):
        ex, _ = _exchange("2026", drop=0.3, seed=seed)
        assert ex.error is None and ex.unknown == [], (seed, ex.error)
        assert VehicleParams.decode(ex.values).naming == "2026", seed
        resent += ex.requests > 8
        short, _ = _exchange("2026", drop=0.3, seed=seed, deadline_s=0.4)
        one_round_failures += isinstance(short.error, ParamTimeout)
    assert one_round_failures > runs // 2 and resent > runs // 2


def test_an_unknown_name_is_an_answer_at_once_and_errors_name_the_parameter() -> None:
    ex, link = _exchange("2026", [("WPNAV_SPEED",)], required=True)
    assert isinstance(ex.error, ParamUnknown) and "no parameter WPNAV_SPEED" in str(ex.error)
    assert link.now <= 0.1 and ex.requests == 1  # answered by PARAM_ERROR on the first round trip
    ex, _ = _exchange("2026", [("WPNAV_SPEED",), ("WP_SPD",)])  # not required: reported, not raised
    assert ex.error is None and ex.unknown == [("WPNAV_SPEED",)] and ex.values == {"WP_SPD": 10.0}
    ex, _ = _exchange("classic", [("WP_ACC",)], set_value=5.0)
    assert isinstance(ex.error, ParamUnknown) and "WP_ACC" in str(ex.error)
    ex, _ = _exchange("classic", [("WPNAV_ACCEL",)], set_value=float("nan"))
    assert isinstance(ex.error, ParamRefused) and "out of range" in str(ex.error)
    ex, _ = _exchange("classic", [("FORMAT_VERSION",)], set_value=1.0)
    assert isinstance(ex.error, ParamRefused) and "permission denied" in str(ex.error)
    ex, _ = _exchange("2026", [("WP_ACC",)], set_value=5.0)
    assert ex.error is None and ex.values == {"WP_ACC": 5.0}
    ex, link = _exchange("2026", [("WP_ACC",)], drop=1.0, deadline_s=2.0)  # a vehicle that never answers
    assert isinstance(ex.error, ParamTimeout) and ex.error.names == ("WP_ACC",)
    assert "no PARAM_VALUE for WP_ACC within 2 s (4 request(s), 0.5 s apart)" in str(ex.error)
