"""Run logs: MCAP (Foxglove opens it; JSON-schema channels /telemetry, /heading_sample, /ground_truth,
/status_text) next to the CSV files, and reading them back for `crankfish log plot`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from host_sdk import fishlink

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
        for topic, message in (("/telemetry", "TELEMETRY"), ("/heading_sample", "HEADING_SAMPLE"),
                               ("/status_text", "STATUS_TEXT")):
            schema = writer.register_schema(name=message, encoding="jsonschema",
                                            data=json.dumps(_schema(message)).encode())
            channels[message] = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema)
        truth_cols = list(result.truth)
        truth_schema = writer.register_schema(name="ground_truth", encoding="jsonschema", data=json.dumps(
            {"type": "object", "properties": {c: {"type": "number"} for c in truth_cols}}).encode())
        truth_channel = writer.register_channel(topic="/ground_truth", message_encoding="json",
                                                schema_id=truth_schema)
        for t, msg in result.telemetry:
            _put(writer, channels["TELEMETRY"], t, {"seq": msg.seq, **dict(msg.fields)})
        for t, msg in result.samples:
            _put(writer, channels["HEADING_SAMPLE"], t, {"seq": msg.seq, **dict(msg.fields)})
        for t, msg in result.status:
            _put(writer, channels["STATUS_TEXT"], t, {"seq": msg.seq, **dict(msg.fields)})
        data = np.column_stack([result.truth[c] for c in truth_cols])[::_TRUTH_STEP]
        for row in data.tolist():
            _put(writer, truth_channel, row[0], dict(zip(truth_cols, row, strict=True)))
        writer.finish()


def _put(writer, channel: int, t_s: float, payload: dict) -> None:
    ns = int(round(t_s * 1e9))
    writer.add_message(channel_id=channel, log_time=ns, publish_time=ns, data=json.dumps(payload).encode())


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
