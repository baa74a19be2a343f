"""Many operators planning at once on stale replicas end like a sequential run in acceptance order.

A pure model of the wire (no I/O): each round every operator with work plans on its own
replica, which lags the ANSP by the whole round; the ANSP takes the requests in a shuffled
order; stale rejections are replanned next round after the replicas catch up.
"""

from __future__ import annotations

import numpy as np
import pytest

from mission.planners import plan_operation
from mission.scenario import load_scenario
from utm_gcs.ansp.audit import sequential_replay
from utm_gcs.ansp import Accepted, Ansp, PlanRequest, Rejected, Replica, encode


@pytest.fixture(scope="module")
def fig2():
    return load_scenario("fig2")


def _concurrent(sc, ops, n_operators: int, seed: int):
    ansp = Ansp(sc)
    replicas = [Replica(sc) for _ in range(n_operators)]
    queues = [list(ops[i::n_operators]) for i in range(n_operators)]
    rng = np.random.default_rng(seed)
    accepted: list[str] = []
    stale = rounds = 0
    while any(queues):
        rounds += 1
        reqs = []
        for who, (rep, q) in enumerate(zip(replicas, queues)):
            if q:
                plan = plan_operation(rep.ledger.costmap, q[0], "exact", sc.planner)
                reqs.append((who, PlanRequest(f"{q[0].op_id}-{rounds}", q[0].op_id, rep.seq, plan.cells)))
        new = []
        for n in rng.permutation(len(reqs)):
            who, req = reqs[n]
            out = ansp.receive(f"op{who}", encode(req))
            reply = out.replies[0][1]
            if isinstance(reply, Accepted):
                accepted.append(req.op_id)
                queues[who].pop(0)
            else:
                assert isinstance(reply, Rejected) and reply.reason == "stale", reply
                stale += 1
            new += out.events
        for rep in replicas:
            for ev in new:
                rep.receive_event(encode(ev))
    return ansp, replicas, accepted, stale, rounds


def test_concurrent_operators_end_like_the_sequential_run_in_acceptance_order(fig2) -> None:
    ops = fig2.operations[:40]
    ansp, replicas, order, stale, rounds = _concurrent(fig2, ops, n_operators=20, seed=3)
    assert stale > 0 and rounds > 2  # the race really happened
    assert sorted(order) == sorted(op.op_id for op in ops)
    for rep in replicas:
        assert rep.ledger.d.tobytes() == ansp.ledger.d.tobytes() and rep.ledger.q.tobytes() == ansp.ledger.q.tobytes()
    # the sequential run of Section III-C in the order the ANSP accepted
    report = sequential_replay(fig2, ansp.ledger, ops)
    assert report.order == tuple(order) and report.ok, report


def test_without_the_stale_rule_two_plans_on_one_stale_map_overlap(fig2) -> None:
    """Why the rule exists: two operators with the same start, goal and time on the same map
    choose the same cells, which the second would have avoided had it seen the first."""
    op = fig2.operations[0]
    rep = Replica(fig2)
    plan = plan_operation(rep.ledger.costmap, op, "exact", fig2.planner)
    ansp = Ansp(fig2)
    first = ansp.receive("a", encode(PlanRequest("1", "x1", 0, plan.cells)))
    second = ansp.receive("b", encode(PlanRequest("2", "x2", 0, plan.cells)))
    assert isinstance(first.replies[0][1], Accepted) and second.replies[0][1].reason == "stale"
    rep.receive_event(first.events[0])
    replanned = plan_operation(rep.ledger.costmap, op, "exact", fig2.planner)
    assert replanned.cells.tolist() != plan.cells.tolist()
