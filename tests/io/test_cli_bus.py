"""``utm-gcs operator`` (embedded ANSP on the in-process bus) and ``utm-gcs ansp`` usage errors."""

from __future__ import annotations

import io
import json
from pathlib import Path

from utm_gcs.ansp import EventStore, fingerprint
from utm_gcs.cli import Environment, ExitStatus, main


def run(*argv: str) -> tuple[ExitStatus, str, str]:
    out, err = io.StringIO(), io.StringIO()
    status = main(list(argv), Environment(stdout=out, stderr=err))
    return status, out.getvalue(), err.getvalue()


def test_operator_without_a_broker_embeds_the_ansp(tmp_path: Path, fig2) -> None:
    status, out, err = run("operator", "--scenario", "fig2", "--name", "local", "--clients", "4", "--ops", ":12",
                           "--store", str(tmp_path), "--out", str(tmp_path / "result.json"))
    assert status is ExitStatus.SUCCESS, err
    doc = json.loads((tmp_path / "result.json").read_text())
    assert len(doc["accepted"]) == 12 and doc["failed"] == [] and len(doc["replica_checksums"]) == 1
    assert {a["operator"] for a in doc["accepted"]} == {f"local-{n}" for n in range(4)}
    assert "12 accepted, 0 failed" in err
    with EventStore(tmp_path, "local", fingerprint(fig2)) as store:  # the embedded ANSP's durable log
        assert store.last_seq() == 12


def test_ansp_needs_a_broker_and_options_are_checked(tmp_path: Path) -> None:
    status, _, err = run("ansp", "--scenario", "fig1", "--store", str(tmp_path))
    assert status is ExitStatus.USAGE and "--mqtt is required" in err
    status, _, err = run("ansp", "--mqtt", "http://x", "--scenario", "fig1", "--store", str(tmp_path))
    assert status is ExitStatus.USAGE and "mqtt://" in err
    status, _, err = run("operator", "--scenario", "fig1", "--name", "a", "--ops", "x:y")
    assert status is ExitStatus.USAGE and "--ops" in err
    status, _, err = run("operator", "--scenario", "nope.toml", "--name", "a")
    assert status is ExitStatus.BAD_INPUT
