"""Run logs: MCAP (Foxglove opens it) next to the CSV files, and reading them back for `crankfish log plot`.

Channels (JSON, with JSON schemas): one per fishlink message the fish sent, every frame of it with its
sequence number (/telemetry, /heading_sample, /heartbeat, /command_ack, /param_value, /status_text, ...;
together their sequence numbers account for every frame), and /ground_truth from the plant at 100 Hz."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from protocol import fishlink

_TRUTH_STEP = 10  # ground truth at 100 Hz in the logs (the plant steps at 1 kHz)


def _schema(message: str) -> dict:
    props = {}
    for f in fishlink.MESSAGES[message]["field_list"]:
        props[f["name"]] = {"type": "string" if f["base"] == "char" else "integer"}
    return {"type": "object", "properties": {"seq": {"type": "integer"}, **props}}


def write_mcap(result, path: Path) -> None:
    from mcap.writer import Writer

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="crankfish")
        channels = {}
        frames = result.frames or sorted(result.telemetry + result.samples + result.status, key=lambda f: f[0])
        for message in sorted({msg.name for _, msg in frames} | {"TELEMETRY", "HEADING_SAMPLE"}):
            schema = writer.register_schema(name=message, encoding="jsonschema",
                                            data=json.dumps(_schema(message)).encode())
            channels[message] = writer.register_channel(topic="/" + message.lower(), message_encoding="json",
                                                        schema_id=schema)
        truth_cols = list(result.truth)
        truth_schema = writer.register_schema(name="ground_truth", encoding="jsonschema", data=json.dumps(
            {"type": "object", "properties": {c: {"type": "number"} for c in truth_cols}}).encode())
        truth_channel = writer.register_channel(topic="/ground_truth", message_encoding="json",
                                                schema_id=truth_schema)
        for k, (t, msg) in enumerate(frames):
            _put(writer, channels[msg.name], t, {"seq": msg.seq, **dict(msg.fields)}, sequence=k + 1)
        data = np.column_stack([result.truth[c] for c in truth_cols])[::_TRUTH_STEP]
        for row in data.tolist():
            _put(writer, truth_channel, row[0], dict(zip(truth_cols, row, strict=True)))
        writer.finish()


def _put(writer, channel: int, t_s: float, payload: dict, sequence: int = 0) -> None:
    ns = int(round(t_s * 1e9))
    writer.add_message(channel_id=channel, log_time=ns, publish_time=ns, data=json.dumps(payload).encode(),
                       sequence=sequence)


def read_frames(path: Path) -> list[tuple[float, str, dict]]:
    """Every fishlink frame in a log, in the order the host received them: (t, message name, fields)."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if channel.topic != "/ground_truth":
                out.append((message.log_time, message.sequence, schema.name, json.loads(message.data)))
    return [(t / 1e9, name, fields) for t, _, name, fields in sorted(out, key=lambda m: m[:2])]


def read_mcap(path: Path) -> tuple[dict[str, np.ndarray], list[tuple[float, dict]], list[tuple[float, dict]]]:
    """(ground truth columns, [(t, telemetry fields)], [(t, heading-sample fields)])."""
    from mcap.reader import make_reader

    rows, telemetry, samples = [], [], []
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            payload = json.loads(message.data)
            t = message.log_time / 1e9
            if channel.topic == "/ground_truth":
                rows.append(payload)
            elif channel.topic == "/telemetry":
                telemetry.append((t, payload))
            elif channel.topic == "/heading_sample":
                samples.append((t, payload))
    if not rows:
        raise ValueError(f"{path}: no /ground_truth messages (not a crankfish log?)")
    truth = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    return truth, telemetry, samples
