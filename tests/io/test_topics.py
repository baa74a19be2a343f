"""Topic names, wildcard matching and the ACL rule that the in-process bus shares with mosquitto."""

from __future__ import annotations

import doctest

import pytest

import utm_gcs.io.topics as topics_module
from utm_gcs.io.topics import Topics, acl_allows, mosquitto_acl, topic_matches


def test_examples_in_the_docstrings_run() -> None:
    result = doctest.testmod(topics_module)
    assert result.attempted > 0 and result.failed == 0


def test_topic_layout_and_sender() -> None:
    t = Topics("fig2")
    assert (t.events, t.snapshot, t.requests("op1"), t.replies("op1")) == (
        "utm/fig2/events", "utm/fig2/snapshot", "utm/fig2/requests/op1", "utm/fig2/replies/op1")
    assert t.sender_of("utm/fig2/requests/op1") == "op1"
    assert t.sender_of("utm/fig2/replies/op1") is None and t.sender_of("utm/other/requests/op1") is None
    assert t.sender_of("utm/fig2/requests/a/b") is None
    with pytest.raises(ValueError):
        Topics("no/slashes")


@pytest.mark.parametrize("pattern,topic,match", [
    ("utm/+/events", "utm/x/events", True), ("utm/+/events", "utm/x/y/events", False),
    ("utm/#", "utm/x/requests/a", True), ("utm/x", "utm/x/y", False), ("a/b", "a/b", True),
])
def test_topic_matches(pattern, topic, match) -> None:
    assert topic_matches(pattern, topic) is match


@pytest.mark.parametrize("user,topic,write,allowed", [
    ("alice", "utm/x/requests/alice", True, True),
    ("alice", "utm/x/requests/bob", True, False),
    ("alice", "utm/x/requests/+", True, False),
    ("alice", "utm/x/events", True, False),          # only the ANSP writes events
    ("alice", "utm/x/events", False, True),
    ("alice", "utm/x/snapshot", False, True),
    ("alice", "utm/x/replies/alice", False, True),
    ("alice", "utm/x/replies/bob", False, False),
    ("alice", "utm/x/replies/+", False, False),
    ("alice", "utm/#", False, False),
    ("ansp", "utm/x/events", True, True),
    ("ansp", "utm/+/requests/+", False, True),
])
def test_acl_rule(user, topic, write, allowed) -> None:
    assert acl_allows(user, topic, write) is allowed


def test_mosquitto_acl_file_says_the_same() -> None:
    acl = mosquitto_acl(ansp_user="ansp").splitlines()
    assert "pattern write utm/+/requests/%u" in acl and "pattern read utm/+/replies/%u" in acl
    assert acl[acl.index("user ansp") + 1] == "topic readwrite utm/#"
    assert not any(line.startswith("pattern write") and "%u" not in line for line in acl)
