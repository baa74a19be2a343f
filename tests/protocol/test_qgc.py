"""QGroundControl .plan and QGC WPL 110 files: written, read back, identical items; bad files named."""

from __future__ import annotations

import json
import math

import pytest

from utm_gcs.protocol.mission_items import MissionItem
from utm_gcs.protocol.qgc import MissionFileError, from_qgc_plan, from_wpl, to_qgc_plan, to_wpl

HOME = MissionItem.at(16, 37.5072451, -122.2604432, 3.0, frame=0)
ITEMS = [
    MissionItem.at(22, 37.5072451, -122.2604432, 30.0, frame=6),
    MissionItem(178, frame=2, param1=1, param2=4.5, param3=-1),
    MissionItem.at(16, 37.5075123, -122.2601999, 30.0, frame=6, param1=2.0),
    MissionItem.at(82, 37.5079, -122.2598, 30.0, frame=6),
    MissionItem(21, frame=6, param4=math.nan),
]


def _same(a: MissionItem, b: MissionItem) -> bool:
    pa, pb = a.params(), b.params()
    return (a.command, a.frame, a.x, a.y, a.z, a.autocontinue) == (b.command, b.frame, b.x, b.y, b.z, b.autocontinue) \
        and all((math.isnan(u) and math.isnan(v)) or u == v for u, v in zip(pa, pb))


def test_plan_round_trip_keeps_every_item_exactly() -> None:
    doc = to_qgc_plan(ITEMS, HOME)
    text = json.dumps(doc)  # valid JSON: NaN written as null, as QGC does
    assert "NaN" not in text
    home, items = from_qgc_plan(text)
    assert (home.x, home.y, home.z) == (HOME.x, HOME.y, HOME.z)
    assert len(items) == len(ITEMS) and all(_same(a, b) for a, b in zip(ITEMS, items))
    m = doc["mission"]
    assert m["firmwareType"] == 3 and m["plannedHomePosition"] == [37.5072451, -122.2604432, 3.0]
    assert m["items"][0]["params"][4:] == [37.5072451, -122.2604432, 30.0]
    assert m["items"][1]["params"][:3] == [1, 4.5, -1]  # DO_CHANGE_SPEED keeps raw params
    assert [i["doJumpId"] for i in m["items"]] == [1, 2, 3, 4, 5]


def test_wpl_round_trip_and_layout() -> None:
    text = to_wpl(ITEMS, HOME)
    lines = text.splitlines()
    assert lines[0] == "QGC WPL 110" and len(lines) == 2 + len(ITEMS)
    home_fields = lines[1].split("\t")
    assert home_fields[:4] == ["0", "1", "0", "16"] and float(home_fields[8]) == 37.5072451
    home, items = from_wpl(text)
    assert (home.x, home.y) == (HOME.x, HOME.y)
    assert all(_same(a, b) for a, b in zip(ITEMS, items))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "first line must be 'QGC WPL 110'"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\n", "line 2: 10 fields"),
        (
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n2\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n",
            "index 2, expected 1",
        ),
        ("QGC WPL 110\n0\t1\t0\tx\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 2"),
    ],
)
def test_bad_wpl_names_the_line(text: str, message: str) -> None:
    with pytest.raises(MissionFileError, match=message):
        from_wpl(text)


def test_bad_plan_names_the_item() -> None:
    doc = to_qgc_plan(ITEMS, HOME)
    doc["mission"]["items"][2]["params"] = [0, 0]
    with pytest.raises(MissionFileError, match="item 2 has 2 params"):
        from_qgc_plan(doc)
    doc["mission"]["items"][2] = {"type": "ComplexItem"}
    with pytest.raises(MissionFileError, match="item 2 is a 'ComplexItem'"):
        from_qgc_plan(doc)
    with pytest.raises(MissionFileError, match="not JSON"):
        from_qgc_plan("{")
    with pytest.raises(MissionFileError, match="fileType"):
        from_qgc_plan({"fileType": "Fence"})
