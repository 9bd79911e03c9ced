"""The payload schemas (stripeline.proto.payloads): what passes, what is refused naming the field, the size bounds,
and a host that counts malformed samples off the network and keeps going."""

import json
import math
import re
import struct
from pathlib import Path

import pytest

from stripeline.proto import payloads
from stripeline.proto.errors import StripelineError
from stripeline.proto.payloads import PayloadError

REPO = Path(__file__).resolve().parents[1]


def part(**over):
    p = {"id": "st1-0123456789ab", "station": "st1", "seq": 3, "t": 1.7e9, "class": "flat", "decision": "pass",
         "max_height_mm": 4.2, "mean_height_mm": 3.9, "top_range_mm": 0.3, "slope_deg": 1.5, "volume_mm3": 2100.0,
         "footprint_mm2": 500.0, "centroid_mm": [1.5, 40.0], "encoder_span": [1000, 1400], "probability": 0.97,
         "model_id": "rules:paper-001:0a1b2c3d", "recipe": "paper-001", "encoder_start": 990, "encoder_end": 1410,
         "gate_in": 995, "gate_out": 1405, "centre_count": 1200, "reject_at": 1800}
    p.update(over)
    return p


def status(**over):
    s = {"station": "st1", "t": 1.7e9, "running": True, "belt_speed_mm_s": 30.0, "encoder": 1234, "queue": 0,
         "faults": [], "counters": {"frames_captured": 10, "max_latency_ms": 12.5}, "pending": 0, "published": 3,
         "publish_errors": 0, "camera": {"source": "renderer"}, "camera_warnings": [], "mcu": None}
    s.update(over)
    return s


def hm_meta(**over):
    m = {"seq": 3, "id": "st1-0123456789ab", "shape": [2, 3], "dtype": "<f4", "pitch_mm": [0.2, 0.2],
         "origin_mm": [-4.0, 10.0], "units": "mm above the belt", "frame": "belt-fixed map frame (docs/laser.md)"}
    m.update(over)
    return m


def test_good_messages_pass_unchanged_bytes_or_text():
    for data in (json.dumps(part()), json.dumps(part()).encode()):
        assert payloads.parse_part(data, "st1") == part()
    assert payloads.parse_status(json.dumps(status()).encode(), "st1") == status()
    assert payloads.parse_heightmap_attachment(json.dumps(hm_meta())) == hm_meta()
    assert payloads.parse_command_reply(b'{"ok": true, "command": "stop", "done": "stop"}')["done"] == "stop"
    assert [p["seq"] for p in payloads.parse_parts_reply(json.dumps([part(seq=1), part(seq=2)]), "st1")] == [1, 2]
    # the minimal part the store makes from a bare measurement, and a field a newer station may add
    minimal = {k: part()[k] for k in ("id", "station", "seq", "t", "class", "decision")} | {"colour": "red"}
    assert payloads.parse_part(json.dumps(minimal))["colour"] == "red"
    assert issubclass(PayloadError, StripelineError)


@pytest.mark.parametrize("field, value, says", [
    ("seq", 0, "must be from 1"),
    ("seq", "7", "whole number"),
    ("seq", True, "whole number"),
    ("seq", 2.0, "whole number"),
    ("t", float("nan"), "finite"),
    ("max_height_mm", float("inf"), "finite"),
    ("max_height_mm", 1e9, "must be from"),
    ("max_height_mm", "4.2", "must be a number"),
    ("probability", 1.5, "from 0 to 1"),
    ("slope_deg", -1.0, "from 0 to 90"),
    ("volume_mm3", -5.0, "must be from 0"),
    ("decision", "maybe", "one of pass, fail"),
    ("class", 7, "must be text"),
    ("class", "x" * 300, "at most 256 characters"),
    ("station", "a/b", "station id"),
    ("centroid_mm", [1.0], "two values"),
    ("centroid_mm[1]", None, "must be a number"),
    ("encoder_span[0]", 1.5, "whole number"),
    ("reject_at", None, "whole number"),
])
def test_a_bad_part_field_is_named(field, value, says):
    p = part()
    name, _, index = field.partition("[")
    if index:
        p[name] = list(p[name])
        p[name][int(index[:-1])] = value
    else:
        p[name] = value
    with pytest.raises(PayloadError, match=re.escape(says)) as err:
        payloads.parse_part(json.dumps(p))
    assert err.value.field == field
    assert f"field {field!r}" in str(err.value) and "stripeline-proto" in str(err.value)


@pytest.mark.parametrize("missing", ["id", "station", "seq", "t", "class", "decision"])
def test_a_missing_part_field_is_named(missing):
    p = part()
    del p[missing]
    with pytest.raises(PayloadError, match=f"field '{missing}' is missing") as err:
        payloads.parse_part(json.dumps(p))
    assert err.value.field == missing


def test_nan_as_json_literal_is_named_not_passed():
    text = json.dumps(part()).replace('"max_height_mm": 4.2', '"max_height_mm": NaN')
    with pytest.raises(PayloadError, match="'max_height_mm' must be a finite number"):
        payloads.parse_part(text)


def test_a_part_from_another_station_is_refused():
    with pytest.raises(PayloadError, match="it came from station 'st2'") as err:
        payloads.parse_part(json.dumps(part()), "st2")
    assert err.value.field == "station"
    with pytest.raises(PayloadError, match="'station'"):
        payloads.parse_status(json.dumps(status()), "st2")


@pytest.mark.parametrize("data, says", [
    (b"\xff\xfe", "not UTF-8"),
    (b"{not json", "not JSON"),
    (b"[1, 2]", "must be a JSON object, got list"),
    (b"[" * 100000 + b"]" * 100000, "nests too deeply"),
    (b'{"seq": ' + b"9" * 5000 + b"}", "not JSON"),
    (b" " * (payloads.MAX_MESSAGE_BYTES + 1), "over the 262144"),
])
def test_malformed_messages_are_refused_plainly(data, says):
    with pytest.raises(PayloadError, match=says) as err:
        payloads.parse_part(data)
    assert err.value.field is None


def test_status_fields_are_checked():
    with pytest.raises(PayloadError, match="'counters.frames_captured' must be a number"):
        payloads.parse_status(json.dumps(status(counters={"frames_captured": "ten"})))
    with pytest.raises(PayloadError, match="'faults\\[1\\]' must be text"):
        payloads.parse_status(json.dumps(status(faults=["jam", 3])))
    with pytest.raises(PayloadError, match="'faults' must hold at most 100"):
        payloads.parse_status(json.dumps(status(faults=["jam"] * 101)))
    with pytest.raises(PayloadError, match="'running' must be true or false"):
        payloads.parse_status(json.dumps(status(running="yes")))
    with pytest.raises(PayloadError, match="'t' is missing"):
        payloads.parse_status(json.dumps({"station": "st1"}))
    with pytest.raises(PayloadError, match="'mcu' must be a JSON object or null"):
        payloads.parse_status(json.dumps(status(mcu=[1])))


def test_parts_reply_is_bounded_and_each_part_checked():
    with pytest.raises(PayloadError, match="JSON array"):
        payloads.parse_parts_reply(json.dumps(part()))
    with pytest.raises(PayloadError, match="'seq'"):
        payloads.parse_parts_reply(json.dumps([part(seq=1), part(seq=-1)]))
    with pytest.raises(PayloadError, match="over the 5000"):
        payloads.parse_parts_reply(json.dumps([{}] * (payloads.MAX_PARTS_REPLY + 1)))


def test_command_reply_needs_ok():
    with pytest.raises(PayloadError, match="'ok' is missing"):
        payloads.parse_command_reply(b'{"error": "refused"}')
    with pytest.raises(PayloadError, match="'error' must be text"):
        payloads.parse_command_reply(b'{"ok": false, "error": 5}')


def test_heightmap_shape_must_match_the_payload_and_stay_bounded():
    meta = payloads.parse_heightmap_attachment(json.dumps(hm_meta()))
    values = [0.0, 1.5, float("nan"), -2.0, 3.25, 1e-3]
    blob = struct.pack("<6f", *values)
    cells = payloads.decode_heightmap(meta, blob)
    want = struct.unpack("<6f", blob)         # float32 as the station sent it, little-endian whatever this host is
    assert len(cells) == 6 and math.isnan(cells[2])
    assert [c for i, c in enumerate(cells) if i != 2] == [w for i, w in enumerate(want) if i != 2]
    with pytest.raises(PayloadError, match="is 20 bytes but field 'shape' 2 x 3 of <f4 needs 24") as err:
        payloads.decode_heightmap(meta, struct.pack("<5f", *values[:5]))
    assert err.value.field == "shape"
    with pytest.raises(PayloadError, match="over the 1048576 cells") as err:
        payloads.parse_heightmap_attachment(json.dumps(hm_meta(shape=[2048, 1024])))
    assert err.value.field == "shape"
    for shape, says in (([0, 3], "'shape\\[0\\]' must be from 1"), ([3], "two values"), ([2, 9000], "'shape\\[1\\]'")):
        with pytest.raises(PayloadError, match=says):
            payloads.parse_heightmap_attachment(json.dumps(hm_meta(shape=shape)))
    with pytest.raises(PayloadError, match="'dtype' must be one of <f4"):
        payloads.parse_heightmap_attachment(json.dumps(hm_meta(dtype="<f8")))
    with pytest.raises(PayloadError, match="'pitch_mm\\[0\\]' must be from"):
        payloads.parse_heightmap_attachment(json.dumps(hm_meta(pitch_mm=[0.0, 0.2])))


def test_zenoh_md_names_the_schema_home_and_every_field():
    """proto/zenoh.md documents the messages; payloads.py is their one home: every field it checks is in the doc."""
    doc = (REPO / "proto" / "zenoh.md").read_text()
    assert "stripeline/proto/payloads.py" in doc
    for schema in (payloads.PART, payloads.HEIGHTMAP_ATTACHMENT, payloads.STATUS, payloads.COMMAND_REPLY):
        undocumented = [name for name in schema.names if f"`{name}`" not in doc and f'"{name}"' not in doc]
        assert not undocumented, f"{schema.what}: fields not in proto/zenoh.md: {undocumented}"


# ---- issue 14: the part message of a station with two heads, and the colour head's cloud ----------------------

def head(**over):
    h = {"max_height_mm": 20.1, "mean_height_mm": 19.8, "top_range_mm": 0.4, "slope_deg": 1.0, "volume_mm3": 21000.0,
         "footprint_mm2": 1050.0, "class": "flat", "decision": "pass"}
    h.update(over)
    return h


def two_heads(**over):
    p = part(heads={"laser": head(), "colour": head(max_height_mm=20.3, capture_count=1210, points=5400,
                                                    process_ms=61.5)},
             class_head="both", agreement={"max_height_mm": 0.2, "volume_pct": -1.1}, disagree=False)
    p.update(over)
    return p


def test_a_two_head_part_and_a_one_head_part_pass():
    assert payloads.parse_part(json.dumps(two_heads()), "st1")["heads"]["colour"]["capture_count"] == 1210
    one = part(heads={"laser": head()}, class_head="laser", missing_head="colour",
               missing_reason="colour head: 12 points reconstructed: lens covered or projector off?")
    assert payloads.parse_part(json.dumps(one))["missing_head"] == "colour"


@pytest.mark.parametrize("over, says", [
    ({"heads": []}, "'heads' must be a JSON object"),
    ({"heads": {"laser": {"class": "flat"}}}, "'heads.laser' is missing 'max_height_mm'"),
    ({"heads": {"colour": head(max_height_mm="20")}}, "'heads.colour.max_height_mm' must be a number"),
    ({"heads": {"colour": head(slope_deg=91.0)}}, "'heads.colour.slope_deg' must be from 0 to 90"),
    ({"heads": {"colour": head(points=-1)}}, "'heads.colour.points' must be from 0"),
    ({"heads": {"colour": head(decision="maybe")}}, "'heads.colour.decision' must be one of pass, fail"),
    ({"class_head": "sonar"}, "'class_head' must be one of laser, colour, both"),
    ({"missing_head": "both"}, "'missing_head' must be one of laser, colour"),
    ({"disagree": "no"}, "'disagree' must be true or false"),
    ({"agreement": {"max_height_mm": "0.2"}}, "'agreement.max_height_mm' must be a number"),
    ({"missing_reason": 5}, "'missing_reason' must be text"),
])
def test_a_bad_head_field_is_named(over, says):
    with pytest.raises(PayloadError, match=re.escape(says)):
        payloads.parse_part(json.dumps(two_heads(**over)))


def test_nan_in_a_head_is_refused():
    with pytest.raises(PayloadError, match="'heads.colour.volume_mm3' must be a finite number"):
        payloads.parse_part(json.dumps(two_heads()).replace('"volume_mm3": 21000.0, "footprint_mm2": 1050.0, '
                                                             '"class": "flat", "decision": "pass", "capture',
                                                             '"volume_mm3": NaN, "footprint_mm2": 1050.0, '
                                                             '"class": "flat", "decision": "pass", "capture'))


def test_colour_cloud_attachment_and_payload_are_checked():
    meta = {"seq": 3, "id": "st1-0123456789ab", "shape": [2, 3], "dtype": "<f4", "frame": "belt", "decimated_from": 9}
    checked = payloads.parse_cloud_attachment(json.dumps(meta))
    blob = struct.pack("<6f", 1.0, 2.0, 3.0, -4.0, 5.5, 0.25)
    assert list(payloads.decode_cloud(checked, blob)) == [1.0, 2.0, 3.0, -4.0, 5.5, 0.25]
    with pytest.raises(PayloadError, match="is 20 bytes but field 'shape' 2 x 3 of <f4 needs 24"):
        payloads.decode_cloud(checked, blob[:20])
    with pytest.raises(PayloadError, match=r"must be \[points, 3\]"):
        payloads.parse_cloud_attachment(json.dumps({**meta, "shape": [2, 4]}))
    with pytest.raises(PayloadError, match=r"'shape\[0\]' must be from 0 to 20000"):
        payloads.parse_cloud_attachment(json.dumps({**meta, "shape": [50_000, 3]}))
    with pytest.raises(PayloadError, match="'seq' is missing"):
        payloads.parse_cloud_attachment(json.dumps({k: v for k, v in meta.items() if k != "seq"}))
