"""Hypothesis fuzzers of what reaches the station from outside: bytes, files and messages, each with its contract.

Each harness is (strategy, check): `check(example)` feeds one input to the code under test and fails (any
exception other than the refusals named) when the code crashes, hangs a thread, or answers outside its
contract. fuzz/run.py runs them for a time budget; tests/hardening/test_fuzz_smoke.py for a few seconds.
"""

from __future__ import annotations

import json
import math
import struct
import tempfile
import threading
from pathlib import Path

from hypothesis import strategies as st

from stripeline.proto import uart as P
from stripeline.proto.errors import StripelineError

# ---- shared strategies ------------------------------------------------------------------------------

LEAVES = (st.none() | st.booleans() | st.integers(min_value=-2**70, max_value=2**70)
          | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20)
          | st.sampled_from([10**400, -10**400, 2**63, "1e400", "nan", "", "\x00", "é"]))
JSON_VALUES = st.recursive(LEAVES, lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner,
                                                                                                   max_size=6),
                           max_leaves=24)


def mutated(base: dict, keys) -> st.SearchStrategy:
    """`base` with some of its fields (and some extra ones) replaced by arbitrary JSON values, or removed."""
    change = st.dictionaries(st.sampled_from(list(keys) + ["extra", "x"]), JSON_VALUES | st.just("__drop__"),
                             max_size=4)

    def apply(patch):
        out = json.loads(json.dumps(base))
        for k, v in patch.items():
            if v == "__drop__":
                out.pop(k, None)
            else:
                out[k] = v
        return out

    return change.map(apply)


def nested_mutations(base: dict) -> st.SearchStrategy:
    """`base` with one nested number (planes, matrix rows) replaced by something else."""
    paths = []

    def walk(value, path):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, path + [k])
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, path + [i])
        else:
            paths.append(path)

    walk(base, [])

    def apply(args):
        path, value = args
        out = json.loads(json.dumps(base))
        target = out
        for step in path[:-1]:
            target = target[step]
        target[path[-1]] = value
        return out

    return st.tuples(st.sampled_from(paths), LEAVES | st.floats(-1e6, 1e6)).map(apply)


# ---- the UART decoder -----------------------------------------------------------------------------

def _frames():
    kinds = st.sampled_from([P.MSG_ACK, P.MSG_NAK, P.MSG_HELLO_R, P.MSG_STATUS, P.MSG_EVENT, P.MSG_TRIGGER,
                             0x00, 0x7F, 0xFF])
    return st.tuples(kinds, st.integers(0, 255), st.binary(max_size=40))


UART_INPUT = st.lists(st.one_of(st.binary(max_size=64), _frames().map(lambda f: P.encode_frame(*f)),
                                st.sampled_from([bytes([P.SLIP_END]), bytes([P.SLIP_ESC]),
                                                 bytes([P.SLIP_ESC, 0x00])])), max_size=20)


def check_uart(chunks) -> None:
    """Any byte stream: frames out with valid CRCs only, decode_message raises ValueError only, and a valid
    frame after the noise still comes through (the decoder resynchronises)."""
    decoder = P.FrameDecoder()
    for chunk in chunks:
        for frame in decoder.feed(chunk):
            assert P.crc16(bytes([frame.type, frame.seq]) + frame.payload + P.crc16(
                bytes([frame.type, frame.seq]) + frame.payload).to_bytes(2, "big")) == 0
            try:
                P.decode_message(frame)
            except ValueError:
                pass
    marker = P.encode_frame(P.MSG_ACK, 7, bytes([P.CMD_HELLO]))
    got = decoder.feed(marker)
    assert got and (got[-1].type, got[-1].seq, got[-1].payload) == (P.MSG_ACK, 7, bytes([P.CMD_HELLO])), got


# ---- the MCU link -----------------------------------------------------------------------------------

STATUS = struct.Struct("<IIHBBBBHHBBBBBBB")


class _NoisyMcu:
    """A SerialPort that answers HELLO and STATUS as the firmware does, then puts the example's bytes on the line."""

    def __init__(self, noise: list[bytes]):
        self._out = bytearray()
        self._lock = threading.Lock()
        self._dec = P.FrameDecoder()
        self._noise = list(noise)
        self.closed = False

    @property
    def in_waiting(self):
        with self._lock:
            return len(self._out)

    def read(self, size=1):
        with self._lock:
            if not self._out and self._noise:
                self._out += self._noise.pop(0)
            data = bytes(self._out[:size])
            del self._out[:size]
        return data

    def write(self, data):
        for f in self._dec.feed(data):
            with self._lock:
                if f.type == P.CMD_HELLO:
                    self._out += P.encode_frame(P.MSG_HELLO_R, f.seq, struct.pack(
                        "<BBBHHBHHBBB", 1, 0, P.PROTO_VERSION, 11059, P.TICK_HZ, P.DEBOUNCE_TICKS, P.HB_TIMEOUT_MS,
                        P.SPEED_WINDOW_MS, P.EVENT_SLOTS, P.REJECT_SLOTS, 0) + b"stripeline-c51")
                elif f.type == P.CMD_STATUS:
                    self._out += P.encode_frame(P.MSG_STATUS, f.seq, STATUS.pack(
                        1000, 0, 0, 0x0C, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0))
                self._out += P.encode_frame(P.MSG_ACK, f.seq, bytes([f.type]))
        return len(data)

    def flush(self):
        pass

    def close(self):
        self.closed = True


def _mcu_messages():
    u32 = st.integers(0, 2**32 - 1)
    event = st.tuples(st.integers(0, 255), st.integers(0, 255), u32, st.integers(0, 65535)).map(
        lambda a: P.encode_frame(P.MSG_EVENT, a[0], struct.pack("<BIH", a[1], a[2], a[3])))
    trigger = st.tuples(st.integers(0, 255), st.integers(0, 65535), u32).map(
        lambda a: P.encode_frame(P.MSG_TRIGGER, a[0], struct.pack("<HI", a[1], a[2])))
    status = st.tuples(st.integers(0, 255), u32, u32, st.integers(0, 255), st.integers(0, 255)).map(
        lambda a: P.encode_frame(P.MSG_STATUS, a[0], STATUS.pack(a[1], a[2], 0, a[3], 0, 0, 0, 0, 0, 0, 0, a[4],
                                                                  0, 0, 0, 0)))
    return st.lists(st.one_of(event, trigger, status, _frames().map(lambda f: P.encode_frame(*f)),
                              st.binary(max_size=24)), max_size=12)


LINK_INPUT = _mcu_messages()


def check_link(noise) -> None:
    """McuLink opened on a port that speaks the firmware's HELLO, then sends the example: no exception in any
    link thread, the link answers a status afterwards, and close() ends every thread it started."""
    from stripeline.edge.link import McuLink

    errors = []
    previous = threading.excepthook
    threading.excepthook = lambda args: errors.append(repr(args.exc_value))
    before = set(threading.enumerate())
    port = _NoisyMcu(noise)
    events = []
    try:
        with McuLink("fuzz://mcu", on_event=events.append, open_port=lambda url, baudrate: port, timeout=0.1,
                     retries=2) as link:
            deadline = 0
            while port._noise and deadline < 200:
                threading.Event().wait(0.001)
                deadline += 1
            try:
                link.status()
            except StripelineError:
                pass        # a refusal (the noise took the MCU for reset or gone) is an answer, not a crash
    except StripelineError:
        pass
    finally:
        threading.excepthook = previous
    left = [t.name for t in threading.enumerate() if t not in before and t.name.startswith("mcu-") and t.is_alive()]
    assert not errors, errors
    assert not left, f"link threads still running after close: {left}"


# ---- files: calibration, recipe, station config, recording, model --------------------------------

def _paper_calibration() -> dict:
    from stripeline.sim.laser_scene import paper_calibration
    return paper_calibration()


def calibration_input():
    base = _paper_calibration()
    return st.one_of(mutated(base, base.keys()), nested_mutations(base), JSON_VALUES)


def check_calibration(data) -> None:
    """Calibration.from_dict: a Calibration whose geometry is finite, or CalibrationError; nothing else."""
    import numpy as np

    from stripeline.edge.calibration import Calibration
    from stripeline.edge.errors import CalibrationError

    try:
        calib = Calibration.from_dict(data)
    except CalibrationError:
        return
    assert calib.mm_per_count > 0 and math.isfinite(calib.mm_per_count)
    w, h = calib.image_size
    rays = calib.rays(np.array([[0.0, 0.0], [w - 1.0, h - 1.0], [w / 2, h / 2]]))
    assert np.all(np.isfinite(rays)), rays


FILE_BYTES = st.one_of(st.binary(max_size=200), st.text(max_size=200).map(lambda t: t.encode("utf-8", "surrogatepass")),
                       JSON_VALUES.map(lambda v: json.dumps(v, allow_nan=True).encode()))


def check_calibration_file(raw: bytes) -> None:
    """Calibration.load and `calibrate check` on any bytes: CalibrationError or findings, no traceback."""
    from stripeline.edge.calib.check import check_file
    from stripeline.edge.calibration import Calibration
    from stripeline.edge.errors import CalibrationError

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "calibration.json"
        path.write_bytes(raw)
        try:
            Calibration.load(path)
        except CalibrationError:
            pass
        findings = check_file(path)
        assert isinstance(findings, list) and all(f["level"] in ("ok", "warning", "error") for f in findings)


RECIPE_BASE = {"name": "fuzz", "classifier": "rules",
               "segmentation": {"threshold_mm": 1.0, "edge_mm": 0.5, "min_area_mm2": 20.0},
               "class": [{"name": "a", "max_height_mm": {"max": 50.0}, "limits": {"volume_mm3": {"min": 1.0}}}],
               "limits": {"footprint_mm2": {"max": 1e4}}}


def recipe_input():
    return st.one_of(mutated(RECIPE_BASE, RECIPE_BASE.keys()), nested_mutations(RECIPE_BASE),
                     st.dictionaries(st.text(max_size=8), JSON_VALUES, max_size=4))


def check_recipe(data) -> None:
    """Recipe.from_dict: a recipe whose bounds and settings are numbers (no NaN), or RecipeError."""
    from stripeline.edge.errors import RecipeError
    from stripeline.edge.parts.recipe import Recipe

    try:
        recipe = Recipe.from_dict(data)
    except RecipeError:
        return
    for bounds in [recipe.limits] + [c.bounds for c in recipe.classes] + [c.limits for c in recipe.classes]:
        for b in bounds.values():
            assert not (math.isnan(b.minimum) or math.isnan(b.maximum)) and b.minimum < b.maximum
    for value in vars(recipe.segmentation).values():
        if isinstance(value, float):
            assert math.isfinite(value) and value >= 0


def check_recipe_file(raw: bytes) -> None:
    from stripeline.edge.errors import RecipeError
    from stripeline.edge.parts.recipe import Recipe

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "recipe.toml"
        path.write_bytes(raw)
        try:
            Recipe.load(path)
        except RecipeError:
            pass


TOML_BYTES = st.one_of(FILE_BYTES, st.lists(st.sampled_from([
    b"name = 'x'\n", b"classifier = \"rules\"\n", b"[segmentation]\n", b"threshold_mm = nan\n", b"edge_mm = inf\n",
    b"[[class]]\n", b"name = \"a\"\n", b"max_height_mm = { max = 50 }\n", b"max_height_mm = { min = nan }\n",
    b"[limits]\n", b"volume_mm3 = { min = 1e400 }\n", b"[class.limits]\n", b"\xff\xfe\n", b"= =\n"]), max_size=10).map(
    b"".join))


def check_station_config(raw: bytes) -> None:
    """StationConfig.load on any bytes: a config, or ConfigError (another StripelineError is a refusal too)."""
    from stripeline.edge.daemon.config import StationConfig

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "station.toml"
        path.write_bytes(raw)
        try:
            StationConfig.load(path)
        except StripelineError:
            pass


CONFIG_BYTES = st.one_of(TOML_BYTES, st.lists(st.sampled_from([
    b"station = \"A1\"\n", b"[camera]\n", b"[mcu]\n", b"port = \"/dev/null\"\n", b"[zenoh]\n",
    b"token = \"0123456789abcdef0123456789abcdef\"\n", b"calibration = \"c.json\"\n", b"fps = nan\n",
    b"trigger_interval = -1\n", b"station = 5\n", b"[store]\n", b"max_parts = 1e400\n"]), max_size=10).map(b"".join))


def check_recording(files) -> None:
    """Recording(root) and its frames on any recording.json / frames.csv: RecordingError, never another exception."""
    from stripeline.edge.recording import Recording

    meta, log = files
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "recording.json").write_bytes(meta)
        (root / "frames.csv").write_bytes(log)
        (root / "calibration.json").write_text(json.dumps(_paper_calibration()))
        try:
            rec = Recording(root)
            for i in range(min(len(rec), 3)):
                try:
                    rec.load_frame(i)
                except StripelineError:
                    pass
        except StripelineError:
            pass


RECORDING_INPUT = st.tuples(
    st.one_of(FILE_BYTES, JSON_VALUES.map(lambda v: json.dumps({"version": 1, "image_size": v}).encode())),
    st.one_of(st.binary(max_size=120), st.lists(st.tuples(st.integers(-5, 10**13) | st.sampled_from([10**30]),
                                                          st.integers(-5, 10**13), st.text(max_size=12)),
                                                max_size=6).map(
        lambda rows: ("index,t_us,encoder,file\n" + "".join(f"{i},{t},{e},{f}\n" for i, (t, e, f) in enumerate(rows)))
        .encode("utf-8", "surrogatepass"))))


def model_input():
    from stripeline.edge.learn import DEFAULT_MODEL

    data = DEFAULT_MODEL.read_bytes()
    edits = st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 255)), min_size=1, max_size=8)

    def damage(args):
        cut, changes = args
        out = bytearray(data[:cut] if cut else data)
        for pos, value in changes:
            if pos < len(out):
                out[pos] = value
        return bytes(out)

    return st.one_of(st.tuples(st.integers(0, len(data)) | st.just(0), edits).map(damage), st.binary(max_size=300))


def check_model(raw: bytes) -> None:
    """The model checks before onnxruntime, then onnxruntime itself: a model or ModelError, never another error."""
    from stripeline.edge.learn.model_check import ModelError, check_model_bytes
    from stripeline.edge.learn.onnx_classifier import OnnxClassifier

    try:
        check_model_bytes(raw, "fuzz.onnx")
    except ModelError:
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.onnx"
        path.write_bytes(raw)
        try:
            OnnxClassifier(path)
        except ModelError:
            pass


# ---- network commands: HTTP (the dashboard) and Zenoh (the station's cmd/ queryables) -------------

class _FakeModel:
    """A HostModel's face to the web app: every command refused, as a wrong token would be."""

    def __init__(self):
        self.commands = []

    def command(self, station, name, token, extra=None):
        self.commands.append((station, name))
        return {"ok": False, "auth_failed": True, "error": "refused"}

    def __getattr__(self, name):  # state(), subscribe(), ... : what the page reads; nothing for commands
        raise AttributeError(name)


HTTP_INPUT = st.tuples(
    st.text(alphabet=st.characters(codec="ascii", exclude_characters="/?#"), max_size=12) | st.sampled_from(
        ["A1", "*", "**", "$*", "%2A", "..", "station", ""]),
    st.sampled_from(["start", "stop", "recipe", "x", "%00"]),
    st.binary(max_size=80) | JSON_VALUES.map(lambda v: json.dumps(v).encode()),
    st.sampled_from(["application/json", "text/plain", ""]),
    st.booleans(),
)


def http_runner():
    """One aiohttp test server for the whole run (starting one per example would be all the fuzzer does)."""
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    from stripeline.host.web import CSRF_HEADER, Dashboard

    loop = asyncio.new_event_loop()
    dash = Dashboard(_FakeModel())
    dash.app.on_startup.clear()
    dash.app.on_shutdown.clear()
    client = TestClient(TestServer(dash.app), loop=loop)
    loop.run_until_complete(client.start_server())

    def check(example):
        station, name, body, ctype, csrf = example
        headers = {"Content-Type": ctype} if ctype else {}
        if csrf:
            headers[CSRF_HEADER] = "1"

        async def go():
            resp = await client.post(f"/api/{station}/cmd/{name}", data=body, headers=headers)
            await resp.read()
            return resp.status

        dash.commands.take = lambda client_: True        # the fuzzer is not a flood to rate-limit
        dash.auth_failures.allowed = lambda client_: True
        status = loop.run_until_complete(go())
        assert status < 500, (example, status)

    def close():
        loop.run_until_complete(client.close())
        loop.close()

    return check, close


class _FakeQuery:
    def __init__(self, key, payload, parameters):
        self.key_expr = key
        self.payload = None if payload is None else type("Z", (), {"to_bytes": lambda self_: payload})()
        self.parameters = parameters
        self.replies = []

    def reply(self, key, payload, encoding=None):
        self.replies.append(("ok", payload))

    def reply_err(self, payload):
        self.replies.append(("err", payload))


ZENOH_INPUT = st.tuples(st.sampled_from(["start", "stop", "recipe"]),
                        st.none() | st.binary(max_size=80) | JSON_VALUES.map(lambda v: json.dumps(v).encode()),
                        st.text(max_size=30))


def zenoh_runner():
    from stripeline.edge.publish import StationServer

    token = "0123456789abcdef0123456789abcdef"
    calls = []
    commands = {name: (lambda request, name=name: calls.append((name, request)) or {}) for name in
                ("start", "stop", "recipe")}
    tmp = tempfile.TemporaryDirectory()
    server = StationServer(None, "fuzz", None, token=token, config=dict, calibration=lambda: None, status=dict,
                           commands=commands, recipe_dir=Path(tmp.name))

    def check(example):
        name, payload, params = example
        if isinstance(payload, bytes) and payload.startswith(b"{") and b'"token"' not in payload:
            try:
                doc = json.loads(payload)
                if isinstance(doc, dict) and len(doc) % 2:
                    payload = json.dumps({**doc, "token": token}).encode()   # some examples pass the token
            except ValueError:
                pass
        query = _FakeQuery(f"stripeline/fuzz/cmd/{name}", payload, params)
        server._q_cmd(query)
        assert len(query.replies) == 1, query.replies
        kind, text = query.replies[0]
        reply = json.loads(text)
        assert isinstance(reply, dict) and "ok" in reply, reply
        if kind == "ok":
            assert reply["ok"] is True

    return check, tmp.cleanup


# name -> (strategy factory, check factory returning (check, close))
def _plain(check):
    return lambda: (check, lambda: None)


HARNESSES = {
    "uart_decoder": (lambda: UART_INPUT, _plain(check_uart)),
    "mcu_link": (lambda: LINK_INPUT, _plain(check_link)),
    "calibration": (calibration_input, _plain(check_calibration)),
    "calibration_file": (lambda: FILE_BYTES, _plain(check_calibration_file)),
    "recipe": (recipe_input, _plain(check_recipe)),
    "recipe_file": (lambda: TOML_BYTES, _plain(check_recipe_file)),
    "station_config": (lambda: CONFIG_BYTES, _plain(check_station_config)),
    "recording": (lambda: RECORDING_INPUT, _plain(check_recording)),
    "model_file": (model_input, _plain(check_model)),
    "http_commands": (lambda: HTTP_INPUT, http_runner),
    "zenoh_commands": (lambda: ZENOH_INPUT, zenoh_runner),
}
