"""A shortened closed-loop robustness experiment on the fig2 plans (one seed, every arm)."""

from __future__ import annotations

import json

import pytest

from utm_gcs.experiments.robustness import ARMS, DELAYS, RobustnessConfig, run_robustness


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("robustness")
    calls = []
    s = run_robustness(seeds=1, out_dir=out, progress=lambda label, done, total: calls.append((label, done, total)))
    s["_out"], s["_calls"] = out, calls
    return s


def row(summary, arm, delay):
    return next(r for r in summary["rows"] if r["arm"] == arm and r["delay"] == delay)


@pytest.mark.slow
def test_writes_summary_and_figures(summary):
    out = summary["_out"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["scenario"] == "fig2" and on_disk["seeds"] == 1
    assert {(r["arm"], r["delay"]) for r in on_disk["rows"]} == {(a, d) for a in ARMS for d in DELAYS}
    for name in ("conformance.png", "congestion.png", "max_lag.png", "aborts.png", "zeta_delayed.png"):
        assert (out / name).stat().st_size > 10_000
    assert on_disk["operations"] + len(on_disk["unflyable"]) + len(on_disk["unplanned"]) == 100
    assert 0 < on_disk["peak_accel_m_s2"] <= on_disk["design_limits"]["design_accel_m_s2"]
    assert 0 <= on_disk["flyable_with_default_wpnav"] <= on_disk["operations"]
    calls = summary["_calls"]
    assert calls[0][1] == 0 and calls[-1][1] == calls[-1][2] == len(ARMS) * len(DELAYS)


def test_config_is_validated():
    with pytest.raises(ValueError, match="control_dt_s"):
        RobustnessConfig(control_dt_s=0.0)
    with pytest.raises(ValueError, match="strictly"):
        RobustnessConfig(accel_fraction=1.0)
    with pytest.raises(ValueError, match="seeds"):
        run_robustness(seeds=0, out_dir="unused")


@pytest.mark.slow
def test_controller_conforms_with_noise_and_delay_better_than_open_loop(summary):
    tc = row(summary, "tc-a0", "delay")
    auto = row(summary, "open-auto", "delay")
    assert tc["conformance_mean"] >= 0.99
    assert tc["conformance_mean"] > auto["conformance_mean"]
    # flown congestion with the controller on is no higher than planned
    assert tc["flown_cumulative_mean"] <= tc["planned_cumulative"] + 1e-9
    assert tc["flown_maximum_max"] <= tc["planned_maximum"] + 1e-9
    assert tc["flown_overload_max"] <= tc["planned_overload"]


@pytest.mark.slow
def test_schedule_term_is_what_recovers_the_delay(summary):
    # (10) as printed (c = 0) keeps the held vehicle late for the rest of its operation
    paper, ours = row(summary, "tc-paper", "delay"), row(summary, "tc-a0", "delay")
    assert ours["conformance_mean"] > paper["conformance_mean"]


@pytest.mark.slow
def test_consensus_spreads_the_delay_to_neighbours(summary):
    a0, a = row(summary, "tc-a0", "delay"), row(summary, "tc-a", "delay")
    assert a["neighbours_max_lag_s_mean"] > a0["neighbours_max_lag_s_mean"]
    assert a["delayed_max_lag_s_mean"] < a0["delayed_max_lag_s_mean"]


@pytest.mark.slow
def test_aborts_fire_exactly_when_the_lag_exceeds_theta(summary):
    theta = summary["config"]["theta_s"]
    for r in summary["runs"]:
        if not r["arm"].startswith("tc-"):
            continue
        # no operation is ever active with |ζ − t| > θ, and every abort happened with |ζ − t| > θ
        assert r["max_abs_lag_s"] <= theta
        assert len(r["abort_lags_s"]) == r["aborts"]
        assert all(abs(lag) > theta for lag in r["abort_lags_s"])
    assert row(summary, "tc-a0", "long")["aborts_total"] >= 1  # a 30 s hold exceeds θ = 15 s
    assert row(summary, "tc-a0", "delay")["aborts_total"] == 0  # a 10 s hold does not


def test_the_conformance_axis_starts_below_every_bar(summary):
    """The 0.90 floor it had hid tc-paper's bars (0.868-0.879): the floor now follows the lowest bar."""
    from utm_gcs.experiments.robustness import conformance_floor

    lowest = min(r["conformance_mean"] for r in summary["rows"])
    floor = conformance_floor(lowest)
    assert floor <= lowest - 0.01 and lowest - floor <= 0.06 and round(floor / 0.05, 6).is_integer()
    assert conformance_floor(0.8686) == 0.85 and conformance_floor(0.995) == 0.95 and conformance_floor(0.01) == 0.0
