"""Properties over random request sequences: whatever operators send, the log alone determines
the state (replicas, snapshots and a restart from the store all agree bit for bit)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from utm_gcs.ansp import (Ansp, AnspConfig, AnspService, EventStore, PlanRequest, ReleaseRequest, Replica, ZoneBox,
                          ZonesRequest, checksum, encode, fingerprint)

_cell = st.tuples(st.integers(2, 9), st.integers(1, 4))
_plan = st.builds(lambda who, op, t0, start, steps, lag: ("plan", who, f"op{op}", t0, start, steps, lag),
                  st.sampled_from(["alice", "bob"]), st.integers(0, 6), st.integers(0, 25), _cell,
                  st.lists(st.sampled_from([(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (2, 0), (3, 0)]),
                           max_size=3), st.integers(0, 3))
_release = st.builds(lambda who, op: ("release", who, f"op{op}"), st.sampled_from(["alice", "bob"]),
                     st.integers(0, 6))
_zones = st.builds(lambda k0, n, i, j, z: ("zones", ZoneBox(k0, k0 + n, i, i + 1, j, j + 1, z)),
                   st.integers(0, 25), st.integers(1, 5), st.integers(0, 11), st.integers(0, 5), st.integers(0, 2))


def _payload(ansp: Ansp, n: int, action) -> tuple[str, bytes]:
    if action[0] == "plan":
        _, who, op, t0, start, steps, lag = action
        cells = [[t0, *start]]
        for dx, dy in steps:
            cells.append([cells[-1][0] + 1, cells[-1][1] + dx, cells[-1][2] + dy])
        return who, encode(PlanRequest(f"r{n}", op, max(0, ansp.seq - lag), np.array(cells)))
    if action[0] == "release":
        return action[1], encode(ReleaseRequest(f"r{n}", action[2], "aborted"))
    return "sdsp", encode(ZonesRequest(f"r{n}", (action[1],)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(actions=st.lists(st.one_of(_plan, _plan, _plan, _release, _zones), min_size=8, max_size=30),
       cut=st.integers(0, 25))
def test_the_log_alone_determines_the_state(small, tmp_path_factory, actions, cut) -> None:
    folder = tmp_path_factory.mktemp("store")
    with EventStore(folder, "p", fingerprint(small)) as store:
        svc = AnspService(small, store, AnspConfig(checksum_every=3), snapshot_every=4)
        ansp = svc.ansp
        replica, late, events = Replica(small, checksum_every=3), None, []
        for n, action in enumerate(actions):
            out = svc.receive(*_payload(ansp, n, action))
            events += out.events
            if n == cut:
                late = Replica(small, checksum_every=3)
                late.load_snapshot(ansp.ledger.snapshot())
        for ev in events:  # in order, each delivered twice (QoS 1 duplicates)
            replica.receive_event(encode(ev))
            replica.receive_event(encode(ev))
            if late is not None:
                late.receive_event(ev)
        event(f"events={min(ansp.seq, 10)}")
        want = (ansp.seq, checksum(ansp.ledger.d, ansp.ledger.q), ansp.ledger.airspace.zones.tobytes())
        assert [e.seq for e in events] == list(range(1, ansp.seq + 1))
        for rep in (replica, late) if late is not None else (replica,):
            assert (rep.seq, rep.ledger.checksum(), rep.ledger.airspace.zones.tobytes()) == want
            assert sorted(rep.ledger.ops) == sorted(ansp.ledger.ops)
        # no accepted plan ever holds a red cell of the zones it was accepted under
        assert int(ansp.ledger.d.min()) >= 0
    with EventStore(folder, "p", fingerprint(small)) as store:
        again = AnspService(small, store, AnspConfig(checksum_every=3), snapshot_every=4).ansp
        assert (again.seq, checksum(again.ledger.d, again.ledger.q), again.ledger.airspace.zones.tobytes()) == want
        assert {k: v.marked for k, v in again.ledger.ops.items()} == {k: v.marked for k, v in ansp.ledger.ops.items()}
