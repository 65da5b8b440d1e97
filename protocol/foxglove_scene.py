"""How a fish appears in Foxglove: one set of channels on a foxglove-sdk Context, fed with the fish's fishlink
messages and its pose; its sinks are an MCAP file (`foxglove.open_mcap`, written in one pass in log-time
order) and/or a live WebSocket server (`foxglove.start_server`), with the same channels either way.

Channels (Foxglove's well-known schemas where one fits, else JSON with a JSON schema that validates it):
    /tf               foxglove.FrameTransform  world -> fish (x, y, psi) and fish -> tail (the tail's base angle)
    /fish             foxglove.SceneUpdate     head (ellipsoid), tail (bar) and caudal fin, in the fish/tail frames
    /trajectory       foxglove.SceneUpdate     a line through the recent path, in the world frame
    /heading_sample   foxglove.PoseInFrame     each heading sample (taken at theta1 = 0) at the fish's position
    /log              foxglove.Log             STATUS_TEXT, at its severity
    /fishlink/<name>  JSON                     every fishlink message from the fish, all its fields and its seq
    /ground_truth     JSON                     the plant's state (a simulated fish only)
Times are nanoseconds: the fish's time in a lockstep run's log, wall time (the SDK's default) live.
"""

from __future__ import annotations

import json
import math
from collections import deque
from typing import Any

import foxglove
from foxglove import channels as fch
from foxglove import messages as fm

from protocol import fishlink

WORLD, FISH, TAIL = "world", "fish", "tail"
# the prototype's outline (hil_sim/plant/params.json): head 0.25 x 0.083 x 0.128 m, spine base 0.12 m behind the
# head's centre, tail 0.17 m, caudal fin 0.082 m long and 0.105 m in span
HEAD_SIZE_M = (0.25, 0.083, 0.128)
TAIL_BASE_X_M = -0.12
TAIL_LENGTH_M = 0.17
FIN_CHORD_M, FIN_SPAN_M = 0.082, 0.105
TRAIL_POINT_S = 0.1  # one trajectory point per 0.1 s of the fish's time ...
TRAIL_POINTS = 600  # ... the last 60 s of them
SCENE_EVERY_S = 1.0  # the fish's primitives and the trajectory again once a second (a viewer joining late sees them)
_RANGES = {"u8": (0, 255), "u16": (0, 65535), "u32": (0, 2**32 - 1), "i8": (-128, 127), "i16": (-32768, 32767),
           "i32": (-(2**31), 2**31 - 1)}
_LOG_LEVELS = {0: fm.LogLevel.Fatal, 1: fm.LogLevel.Fatal, 2: fm.LogLevel.Fatal, 3: fm.LogLevel.Error,
               4: fm.LogLevel.Warning, 5: fm.LogLevel.Info, 6: fm.LogLevel.Info, 7: fm.LogLevel.Debug}


def message_schema(message: str) -> dict:
    """The JSON schema of one fishlink message as logged: its fields with their wire ranges, and seq."""
    props: dict[str, dict] = {"seq": {"type": "integer", "minimum": 0, "maximum": 255}}
    for f in fishlink.MESSAGES[message]["field_list"]:
        if f["base"] == "char":
            props[f["name"]] = {"type": "string"}
        elif f["base"] == "bytes":
            props[f["name"]] = {"type": "string", "pattern": "^([0-9a-f]{2})*$"}  # hex
        else:
            low, high = _RANGES[f["base"]]
            props[f["name"]] = {"type": "integer", "minimum": low, "maximum": high}
    return {"title": f"fishlink.{message}", "type": "object", "properties": props, "required": sorted(props),
            "additionalProperties": False}


def message_json(msg: fishlink.Message) -> dict:
    """A fishlink message as its JSON channel carries it (bytes as hex)."""
    out: dict[str, Any] = {"seq": msg.seq}
    for name, value in msg.fields.items():
        out[name] = value.hex() if isinstance(value, (bytes, bytearray)) else value
    return out


def _stamp(ns: int | None) -> fm.Timestamp | None:
    return None if ns is None else fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _yaw(angle_rad: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(angle_rad / 2), w=math.cos(angle_rad / 2))


def _ns(t_s: float | None) -> int | None:
    return None if t_s is None else int(round(t_s * 1e9))


class FishScene:
    """The fish's channels on `context` (a new foxglove.Context by default). Feed it with `message()` (each
    fishlink message from the fish), `pose()` (where the fish is) and `row()` (a JSON row such as ground truth);
    `t_s` is the message's time in seconds, or None for now (wall time: live)."""

    def __init__(self, context: foxglove.Context | None = None):
        self.context = context if context is not None else foxglove.Context()
        ctx = self.context
        self.tf = fch.FrameTransformChannel("/tf", context=ctx)
        self.fish = fch.SceneUpdateChannel("/fish", context=ctx)
        self.trajectory = fch.SceneUpdateChannel("/trajectory", context=ctx)
        self.heading_sample = fch.PoseInFrameChannel("/heading_sample", context=ctx)
        self.log = fch.LogChannel("/log", context=ctx)
        self._messages = {
            name: foxglove.Channel(f"/fishlink/{name.lower()}", context=ctx, message_encoding="json",
                                   schema=foxglove.Schema(name=f"fishlink.{name}", encoding="jsonschema",
                                                          data=json.dumps(message_schema(name)).encode()))
            for name, spec in fishlink.MESSAGES.items() if spec.get("from") in ("fish", "both")}
        self._rows: dict[str, foxglove.Channel] = {}
        self._trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        self._last_trail_s: float | None = None
        self._last_scene_s: float | None = None
        self.position_m = (0.0, 0.0)
        self.counts: dict[str, int] = {}

    def topics(self) -> list[str]:
        return sorted(["/tf", "/fish", "/trajectory", "/heading_sample", "/log", *self._rows,
                       *(f"/fishlink/{n.lower()}" for n in self._messages)])

    def _count(self, topic: str) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def message(self, msg: fishlink.Message, t_s: float | None = None) -> None:
        """A fishlink message from the fish: on its JSON channel; a STATUS_TEXT also on /log, a HEADING_SAMPLE
        also on /heading_sample."""
        channel = self._messages.get(msg.name)
        if channel is None:
            return
        ns = _ns(t_s)
        channel.log(message_json(msg), log_time=ns)
        self._count(channel.topic())
        if msg.name == "STATUS_TEXT":
            self.log.log(fm.Log(timestamp=_stamp(ns), level=_LOG_LEVELS.get(msg.severity, fm.LogLevel.Unknown),
                                message=msg.text, name="fish"), log_time=ns)
            self._count("/log")
        elif msg.name == "HEADING_SAMPLE":
            x, y = self.position_m
            self.heading_sample.log(fm.PoseInFrame(
                timestamp=_stamp(ns), frame_id=WORLD,
                pose=fm.Pose(position=fm.Vector3(x=x, y=y, z=0.0), orientation=_yaw(msg.heading_mrad / 1000))),
                log_time=ns)
            self._count("/heading_sample")

    def pose(self, x_m: float, y_m: float, psi_rad: float, tail_rad: float = 0.0, t_s: float | None = None) -> None:
        """Where the fish is (world frame, psi CCW from x) and its tail's base angle (relative to the head)."""
        ns = _ns(t_s)
        stamp = _stamp(ns)
        self.position_m = (x_m, y_m)
        self.tf.log(fm.FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=FISH,
                                      translation=fm.Vector3(x=x_m, y=y_m, z=0.0), rotation=_yaw(psi_rad)), log_time=ns)
        self.tf.log(fm.FrameTransform(timestamp=stamp, parent_frame_id=FISH, child_frame_id=TAIL,
                                      translation=fm.Vector3(x=TAIL_BASE_X_M, y=0.0, z=0.0),
                                      rotation=_yaw(tail_rad)), log_time=ns)
        self._count("/tf")
        now = t_s if t_s is not None else _wall_s()
        if self._last_trail_s is None or now - self._last_trail_s >= TRAIL_POINT_S:
            self._trail.append((x_m, y_m))
            self._last_trail_s = now
        if self._last_scene_s is None or now - self._last_scene_s >= SCENE_EVERY_S:
            self._last_scene_s = now
            self.fish.log(self._fish_update(stamp), log_time=ns)
            self.trajectory.log(self._trail_update(stamp), log_time=ns)
            self._count("/fish")
            self._count("/trajectory")

    def row(self, topic: str, row: dict, t_s: float | None = None) -> None:
        """A JSON row of numbers on its own channel (e.g. /ground_truth), its schema from the first row."""
        channel = self._rows.get(topic)
        if channel is None:
            schema = {"type": "object", "properties": {k: {"type": "number"} for k in row}, "required": sorted(row)}
            channel = foxglove.Channel(topic, context=self.context, message_encoding="json",
                                       schema=foxglove.Schema(name=topic.strip("/"), encoding="jsonschema",
                                                              data=json.dumps(schema).encode()))
            self._rows[topic] = channel
        channel.log(row, log_time=_ns(t_s))
        self._count(topic)

    @staticmethod
    def _fish_update(stamp: fm.Timestamp | None) -> fm.SceneUpdate:
        head = fm.SpherePrimitive(pose=fm.Pose(position=fm.Vector3(), orientation=_yaw(0.0)),
                                  size=fm.Vector3(x=HEAD_SIZE_M[0], y=HEAD_SIZE_M[1], z=HEAD_SIZE_M[2]),
                                  color=fm.Color(r=0.95, g=0.55, b=0.1, a=1.0))
        tail = fm.CubePrimitive(pose=fm.Pose(position=fm.Vector3(x=-TAIL_LENGTH_M / 2), orientation=_yaw(0.0)),
                                size=fm.Vector3(x=TAIL_LENGTH_M, y=0.02, z=0.05),
                                color=fm.Color(r=0.9, g=0.8, b=0.2, a=1.0))
        fin = fm.CubePrimitive(pose=fm.Pose(position=fm.Vector3(x=-TAIL_LENGTH_M - FIN_CHORD_M / 2),
                                            orientation=_yaw(0.0)),
                               size=fm.Vector3(x=FIN_CHORD_M, y=0.004, z=FIN_SPAN_M),
                               color=fm.Color(r=0.2, g=0.5, b=0.9, a=1.0))
        return fm.SceneUpdate(entities=[
            fm.SceneEntity(timestamp=stamp, frame_id=FISH, id="head", frame_locked=True, spheres=[head]),
            fm.SceneEntity(timestamp=stamp, frame_id=TAIL, id="tail", frame_locked=True, cubes=[tail, fin])])

    def _trail_update(self, stamp: fm.Timestamp | None) -> fm.SceneUpdate:
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.01,
                                pose=fm.Pose(position=fm.Vector3(), orientation=_yaw(0.0)),
                                points=[fm.Point3(x=x, y=y, z=0.0) for x, y in self._trail],
                                color=fm.Color(r=0.3, g=0.8, b=0.3, a=1.0))
        return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="trajectory",
                                                       lines=[line])])


def _wall_s() -> float:
    import time

    return time.time()


class DeadReckoning:
    """Where a real fish probably is, from its telemetry alone (no position sensor): heading from the IMU, speed
    from the measured tail-beat frequency times a stride (metres per beat). For the live view only."""

    STRIDE_M = 0.32  # m per tail beat: the paper's 0.32 m/s at 1 Hz (docs/design.md)

    def __init__(self) -> None:
        self.x_m = self.y_m = 0.0
        self._last_ms: int | None = None

    def update(self, telemetry: fishlink.Message) -> tuple[float, float, float]:
        psi = telemetry.heading_mrad / 1000
        now_ms = telemetry.time_ms
        if self._last_ms is not None:
            dt_s = ((now_ms - self._last_ms) & 0xFFFFFFFF) / 1000  # the fish's u32 ms wraps
            if dt_s < 1.0:
                speed = self.STRIDE_M * max(0.0, telemetry.freq_meas_mhz / 1000)
                self.x_m += speed * math.cos(psi) * dt_s
                self.y_m += speed * math.sin(psi) * dt_s
        self._last_ms = now_ms
        return self.x_m, self.y_m, psi
