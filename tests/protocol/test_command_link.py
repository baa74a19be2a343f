"""Command/ack and liveness machines against vehicle-role counterparts over a faulty in-memory link.

Each case scripts one fault (drop, duplicate, delay = reorder) on real MAVLink bytes and a fake
clock, and checks what the GCS machine concludes and what the vehicle did.
"""

from __future__ import annotations

import itertools
from typing import Any

import pytest
from memlink import Fault, Group, Link
from vehicle_roles import CommandResponder, HeartbeatSource

from utm_gcs.protocol import MavCodec, mavlink
from utm_gcs.protocol.command import CommandFailed, CommandResult, CommandSender, CommandState, CommandTimeout
from utm_gcs.protocol.liveness import LinkMonitor, PeerLost, PeerUp

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CALIBRATE = mavlink.MAV_CMD_PREFLIGHT_CALIBRATION
FAILED = 4


def _sent(link: Link, kind: str = "COMMAND_LONG") -> int:
    return sum(1 for who, k in link.log if who == "gcs" and k == kind)


def _arm(**kw: Any) -> CommandSender:
    cmd = CommandSender(1, 1, ARM, 1, retry_s=1.0, retries=3, **kw)
    cmd.start(0.0)
    return cmd


def test_dropped_command_is_retried_with_confirmation_and_acked_once_executed() -> None:
    vehicle = CommandResponder()
    cmd = _arm()
    link = Link(cmd, vehicle, faults=(Fault("gcs", "COMMAND_LONG", 1),))
    link.run(10.0)
    assert cmd.state is CommandState.DONE and cmd.result is CommandResult.ACCEPTED
    assert vehicle.executed == [(ARM, 1, pytest.approx(1.0))]  # only the retry got there
    assert link.now == pytest.approx(1.05)


@pytest.mark.parametrize(("dedupe", "runs"), [(False, 2), (True, 1)])
def test_lost_ack_means_a_retry_the_vehicle_may_run_twice(dedupe: bool, runs: int) -> None:
    # ArduPilot ignores `confirmation` (dedupe=False): the arm runs twice; harmless for idempotent
    # commands, which is why the GCS retries only those it can repeat. The GCS sees one success.
    vehicle = CommandResponder(dedupe=dedupe)
    cmd = _arm()
    link = Link(cmd, vehicle, faults=(Fault("vehicle", "COMMAND_ACK", 1),))
    link.run(10.0)
    assert cmd.state is CommandState.DONE and _sent(link) == 2
    assert vehicle.executions(ARM) == runs
    assert [c for _, c, _ in vehicle.executed] == [0, 1][:runs]


def test_duplicate_acks_change_nothing_after_the_first() -> None:
    vehicle = CommandResponder(results={ARM: FAILED})
    cmd = _arm()
    link = Link(cmd, vehicle, faults=(Fault("vehicle", "COMMAND_ACK", 1, "duplicate", 0.5),))
    link.run(10.0)
    assert isinstance(cmd.error, CommandFailed) and cmd.result is CommandResult.FAILED
    error = cmd.error
    for _ in range(40):  # the copy arrives 0.5 s later; the timer stays off and no retry goes out
        link.step()
    assert [k for who, k in link.log if who == "vehicle"] == ["COMMAND_ACK", "COMMAND_ACK"]
    assert cmd.error is error and cmd.next_deadline() is None and _sent(link) == 1


def test_a_stale_ack_for_another_command_is_ignored() -> None:
    vehicle = CommandResponder(results={ARM: FAILED})
    mode = CommandSender(1, 1, SET_MODE, 1, 4, retry_s=1.0)
    mode.start(0.0)
    # the first SET_MODE ack is held for 2 s: the retry's ack finishes SET_MODE at ~1.05 s
    link = Link(mode, vehicle, faults=(Fault("vehicle", "COMMAND_ACK", 1, "delay", 2.0),
                                       Fault("vehicle", "COMMAND_ACK", 3)))  # ARM's first ack is lost
    link.run(10.0)
    assert mode.state is CommandState.DONE and link.now == pytest.approx(1.05)
    arm = CommandSender(1, 1, ARM, 1, retry_s=1.0)
    arm.start(link.now)
    link.gcs = arm
    link.run(10.0)
    # the stale SET_MODE ACCEPTED arrived at ~2.05 s while ARM waited; ARM kept waiting for its own
    assert ("vehicle", "COMMAND_ACK") in link.log and vehicle.executions(ARM) == 2
    assert isinstance(arm.error, CommandFailed) and arm.error.command == ARM
    assert link.now > 2.05


def test_an_ack_reordered_behind_a_later_command_still_finishes_its_own_command() -> None:
    vehicle = CommandResponder(results={ARM: FAILED})
    mode = CommandSender(1, 1, SET_MODE, 1, 4, retry_s=1.0)
    arm = CommandSender(1, 1, ARM, 1, retry_s=1.0)
    mode.start(0.0)
    link = Link(Group(mode, arm), vehicle, faults=(Fault("vehicle", "COMMAND_ACK", 1, "delay", 0.6),))
    link.step()
    arm.start(link.now)
    done_at: dict[str, float] = {}
    while not link.gcs.finished and link.now < 5.0:
        link.step()
        for name, machine in (("mode", mode), ("arm", arm)):
            if machine.finished:
                done_at.setdefault(name, link.now)
    assert done_at["arm"] < done_at["mode"] == pytest.approx(0.65)  # ARM's ack overtook SET_MODE's
    assert mode.result is CommandResult.ACCEPTED and isinstance(arm.error, CommandFailed)
    assert _sent(link) == 2  # the held ack came before the retry timer: nothing resent


def test_in_progress_then_accepted_outlasts_the_retry_budget_without_resending() -> None:
    vehicle = CommandResponder(slow={CALIBRATE: 3.0})
    cmd = CommandSender(1, 1, CALIBRATE, retry_s=1.0, retries=1)  # would time out at 2 s unheard
    cmd.start(0.0)
    # an early IN_PROGRESS is held until after the final ACCEPTED: it must not reopen the command
    link = Link(cmd, vehicle, faults=(Fault("vehicle", "COMMAND_ACK", 2, "delay", 3.5),))
    link.run(10.0)
    assert cmd.state is CommandState.DONE and cmd.result is CommandResult.ACCEPTED
    assert link.now == pytest.approx(3.05, abs=0.06) and _sent(link) == 1 and vehicle.executions(CALIBRATE) == 1
    assert 0 < cmd.progress < 100
    for _ in range(40):
        link.step()
    assert cmd.state is CommandState.DONE and cmd.next_deadline() is None and _sent(link) == 1


@pytest.mark.parametrize("lost", ["COMMAND_LONG", "COMMAND_ACK"])
def test_deadline_exceeded_is_a_typed_error_naming_the_command(lost: str) -> None:
    vehicle = CommandResponder()
    cmd = _arm()
    sender = "gcs" if lost == "COMMAND_LONG" else "vehicle"
    link = Link(cmd, vehicle, faults=tuple(Fault(sender, lost, n) for n in range(1, 5)))
    link.run(10.0)
    assert isinstance(cmd.error, CommandTimeout) and isinstance(cmd.error, TimeoutError)
    assert cmd.error.command == ARM and cmd.error.result is None
    assert str(cmd.error).startswith("MAV_CMD_COMPONENT_ARM_DISARM: no COMMAND_ACK after 4 attempt(s)")
    assert link.now == pytest.approx(4.0, abs=0.06)
    # with every ack lost the vehicle armed four times yet the GCS must report failure
    assert vehicle.executions(ARM) == (0 if lost == "COMMAND_LONG" else 4)


# -- liveness -------------------------------------------------------------------------------------

def _events(link: Link, monitor: LinkMonitor, until_s: float) -> list[PeerUp | PeerLost]:
    link.run(until_s)
    return monitor.pop_events()


def test_one_dropped_heartbeat_inside_the_timeout_loses_nothing() -> None:
    monitor = LinkMonitor(timeout_s=3.0, period_s=1.0)
    monitor.start(0.0)
    link = Link(monitor, HeartbeatSource(), faults=(Fault("vehicle", "HEARTBEAT", 3),))
    events = _events(link, monitor, 10.0)
    assert [type(e) for e in events] == [PeerUp] and monitor.is_alive(1)


def test_duplicated_heartbeats_bring_the_peer_up_once() -> None:
    monitor = LinkMonitor(timeout_s=3.0, period_s=1.0)
    monitor.start(0.0)
    faults = tuple(Fault("vehicle", "HEARTBEAT", n, "duplicate") for n in range(1, 6))
    link = Link(monitor, HeartbeatSource(), faults=faults)
    events = _events(link, monitor, 5.0)
    assert sum(1 for who, k in link.log if who == "vehicle" and k == "HEARTBEAT") == 10
    assert [type(e) for e in events] == [PeerUp]


def test_three_lost_heartbeats_lose_the_peer_once_and_the_next_brings_it_back() -> None:
    monitor = LinkMonitor(timeout_s=3.0, period_s=1.0)
    monitor.start(0.0)
    faults = tuple(Fault("vehicle", "HEARTBEAT", n) for n in (2, 3, 4))
    link = Link(monitor, HeartbeatSource(), faults=faults)
    events = _events(link, monitor, 6.0)
    assert [type(e) for e in events] == [PeerUp, PeerLost, PeerUp]
    lost = events[1]
    assert isinstance(lost, PeerLost) and lost.silent_s == pytest.approx(3.0, abs=0.06)
    assert lost.at_s == pytest.approx(3.05, abs=0.06) and events[2].at_s == pytest.approx(4.05, abs=0.06)


def test_gcs_heartbeats_keep_a_one_second_cadence_at_the_vehicle_despite_a_delayed_one() -> None:
    monitor = LinkMonitor(timeout_s=3.0, period_s=1.0)
    monitor.start(0.0)
    vehicle = HeartbeatSource()
    link = Link(monitor, vehicle, faults=(Fault("gcs", "HEARTBEAT", 3, "delay", 1.5),))
    link.run(5.5)
    # sent at 0..5 s; the one from 2 s arrives at 3.5 s, behind the one from 3 s
    assert vehicle.heard == pytest.approx([0.0, 1.0, 3.0, 3.5, 4.0, 5.0], abs=0.06)


def _gaps(times: list[float], after_s: float) -> list[float]:
    later = [t for t in times if t >= after_s]
    return [b - a for a, b in itertools.pairwise(later)]


@pytest.mark.parametrize("stream_s", [None, 0.1])  # heartbeat rate only, or time_boot_ms too
def test_gcs_heartbeat_follows_a_vehicle_clock_running_eight_times_faster(stream_s: float | None) -> None:
    monitor = LinkMonitor(timeout_s=3.0, period_s=1.0)
    monitor.start(0.0)
    vehicle = HeartbeatSource(time_scale=8.0, stream_s=stream_s)
    link = Link(monitor, vehicle, tick_s=0.01)
    link.run(4.0)
    assert monitor.time_scale == pytest.approx(8.0, rel=0.1)
    gaps = _gaps(vehicle.heard, after_s=1.0)
    assert len(gaps) >= 20 and max(gaps) * 8.0 <= 1.0 + 0.1  # one per vehicle second (± a tick)


def test_a_fixed_time_scale_or_a_real_time_vehicle_keeps_one_heartbeat_per_second() -> None:
    for monitor, scale in ((LinkMonitor(period_s=1.0, time_scale=1.0), 8.0), (LinkMonitor(period_s=1.0), 1.0)):
        monitor.start(0.0)
        vehicle = HeartbeatSource(time_scale=scale, stream_s=0.1)
        Link(monitor, vehicle, tick_s=0.01).run(4.5)
        assert monitor.time_scale == pytest.approx(1.0, abs=0.05)
        assert _gaps(vehicle.heard, after_s=0.0) == pytest.approx([1.0] * 4, abs=0.02)


def test_a_slower_vehicle_never_slows_the_heartbeat_below_one_per_second_and_a_reboot_resets() -> None:
    monitor = LinkMonitor(period_s=1.0, max_time_scale=20.0)
    monitor.start(0.0)
    vehicle = HeartbeatSource(time_scale=0.5, stream_s=0.1)
    link = Link(monitor, vehicle, tick_s=0.01)
    link.run(3.0)
    assert monitor.time_scale == 1.0
    vehicle.time_scale, vehicle.booted_at = 4.0, link.now  # rebooted as a faster sim: time_boot_ms restarts
    link.run(3.5)
    assert monitor.time_scale == pytest.approx(4.0, rel=0.05)  # pre-reboot samples were dropped
    vehicle.time_scale = 100.0
    link.run(6.0)
    assert monitor.time_scale == 20.0  # clipped at max_time_scale



def test_a_caller_sleeping_to_the_deadline_is_told_when_the_measured_clock_brings_the_next_heartbeat_closer() -> None:
    """The router sleeps until ``next_deadline()``. Asked before the vehicle's clock was measured,
    that deadline is a whole second of ``now`` away: 25 vehicle seconds for a simulator at speed-up
    25, past FS_GCS_TIMEOUT (5 s), so a vehicle armed meanwhile fell into its GCS failsafe (seen on
    an idle machine with ``demo --connect``). ``pop_rescheduled()`` tells the caller to ask again."""
    monitor = LinkMonitor(timeout_s=3.0, period_s=1.0)
    monitor.start(0.0)
    vehicle = HeartbeatSource(time_scale=25.0, stream_s=0.01)
    tx, rx = MavCodec(1, 1), MavCodec(255, 190)
    now, planned, heard = 0.0, monitor.next_deadline(), [0.0]
    monitor.pop_outgoing()
    while now < 1.0:
        now = round(now + 0.002, 9)
        if vehicle.next_deadline() <= now:
            vehicle.handle_timeout(now)
        for msg in vehicle.pop_outgoing():
            for got in rx.decode(tx.encode(msg)):
                monitor.receive(got, now)
        if monitor.pop_rescheduled():  # as the router's ticker: woken, it plans its sleep again
            planned = monitor.next_deadline()
        if planned is not None and now >= planned:
            monitor.handle_timeout(now)
            planned = monitor.next_deadline()
        heard += [now for m in monitor.pop_outgoing() if m.get_type() == "HEARTBEAT"]
    vehicle_gaps = [25.0 * g for g in _gaps(heard, after_s=0.0)]
    # three of its 1 Hz heartbeats (2 vehicle seconds) measure the clock; from then on one per vehicle second
    assert len(vehicle_gaps) >= 20 and max(vehicle_gaps) <= 2.0 + 0.1, vehicle_gaps[:5]
    assert max(vehicle_gaps[3:]) <= 1.25 + 0.1

class _TakeoffOnce(CommandResponder):
    """ArduCopter's TAKEOFF (Copter::do_user_takeoff): accepted when landed, FAILED once climbing."""

    def receive(self, msg: Any, now: float) -> None:
        if msg.get_type() == "COMMAND_LONG" and int(msg.command) == mavlink.MAV_CMD_NAV_TAKEOFF and self.executed:
            self.results[mavlink.MAV_CMD_NAV_TAKEOFF] = FAILED  # "can't takeoff again"
        super().receive(msg, now)


def test_a_refused_retry_of_a_lost_acked_takeoff_is_ambiguous_not_a_plain_failure() -> None:
    vehicle = _TakeoffOnce()
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30, retry_s=1.0, retries=3)
    cmd.start(0.0)
    link = Link(cmd, vehicle, faults=(Fault("vehicle", "COMMAND_ACK", 1),))  # the ACCEPTED is lost
    link.run(10.0)
    assert vehicle.executions(mavlink.MAV_CMD_NAV_TAKEOFF) == 2 and _sent(link) == 2
    assert cmd.state is CommandState.ERROR and isinstance(cmd.error, CommandFailed)
    assert cmd.error.attempts == 2 and cmd.error.ambiguous and "may have been executed" in str(cmd.error)


def test_a_refusal_of_the_first_attempt_is_not_ambiguous() -> None:
    vehicle = CommandResponder(results={ARM: FAILED})
    cmd = _arm()
    Link(cmd, vehicle).run(10.0)
    assert isinstance(cmd.error, CommandFailed) and cmd.error.attempts == 1 and not cmd.error.ambiguous


@pytest.mark.parametrize("settle_s", [0.0, 0.3])
def test_a_duplicated_takeoff_whose_refusal_overtakes_its_acceptance_settles_on_accepted(settle_s: float) -> None:
    """Seen through a lossy relay (issue 18): TAKEOFF sent once, duplicated on the way; the vehicle runs the
    first copy (ACCEPTED) and refuses the second (FAILED, "can't takeoff again"), and the ACCEPTED arrives
    last. Waiting ``settle_s`` after a refusal for an ACCEPTED of the same command gets it right."""
    vehicle = _TakeoffOnce()
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30, retry_s=1.0, retries=3,
                        settle_s=settle_s)
    cmd.start(0.0)
    link = Link(cmd, vehicle, faults=(Fault("gcs", "COMMAND_LONG", 1, "duplicate"),
                                      Fault("vehicle", "COMMAND_ACK", 1, "delay", 0.1)))  # the ACCEPTED, held
    link.run(10.0)
    assert [conf for _, conf, _ in vehicle.executed] == [0, 0]  # sent once, carried twice
    if settle_s:
        assert cmd.state is CommandState.DONE and cmd.result is CommandResult.ACCEPTED and cmd.error is None
    else:  # the first final answer taken as it came: the refusal of the duplicate
        assert cmd.state is CommandState.ERROR and isinstance(cmd.error, CommandFailed) and not cmd.error.ambiguous


def test_a_refusal_stands_once_settled_and_nothing_is_resent_meanwhile() -> None:
    vehicle = CommandResponder(results={ARM: FAILED})
    cmd = CommandSender(1, 1, ARM, 1, retry_s=0.2, retries=5, settle_s=0.5)
    cmd.start(0.0)
    link = Link(cmd, vehicle)
    link.run(10.0)
    assert cmd.state is CommandState.ERROR and isinstance(cmd.error, CommandFailed) and cmd.error.attempts == 1
    assert _sent(link) == 1 and vehicle.executions(ARM) == 1 and 0.5 <= link.now <= 0.7
    late = CommandSender(1, 1, ARM, 1, retry_s=0.2, retries=5, settle_s=5.0)  # the caller's deadline comes first
    late.start(0.0)
    Link(late, CommandResponder(results={ARM: FAILED})).run(1.0)
    assert late.settling and not late.finished
    late.settle_now()
    assert late.state is CommandState.ERROR and isinstance(late.error, CommandFailed)
