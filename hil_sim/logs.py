"""Run logs: MCAP (Foxglove opens it) next to the CSV files, and reading them back for `crankfish log plot`.

The MCAP file is written by foxglove-sdk through protocol.foxglove_scene (the channels a live view has: /tf,
/fish, /trajectory, /heading_sample, /log with Foxglove's well-known schemas; /fishlink/<name>, every frame the
fish sent with its sequence number, together accounting for every frame; /ground_truth from the plant at
100 Hz), in one pass in log-time order (the fish's time)."""

from __future__ import annotations

import csv
import heapq
import json
from pathlib import Path

import numpy as np

from protocol import fishlink

_TRUTH_STEP = 10  # ground truth at 100 Hz in the logs (the plant steps at 1 kHz)
_LEGACY_TOPICS = {"/telemetry": "TELEMETRY", "/heading_sample": "HEADING_SAMPLE"}  # logs written before fishlink/


def write_mcap(result, path: Path) -> None:
    """The run as one MCAP file: frames and ground truth merged by time (ties: the plant's state first)."""
    import foxglove

    from protocol.foxglove_scene import FishScene

    path.parent.mkdir(parents=True, exist_ok=True)
    scene = FishScene()
    frames = result.frames or sorted(result.telemetry + result.samples + result.status, key=lambda f: f[0])
    cols = list(result.truth)
    rows = np.column_stack([result.truth[c] for c in cols])[::_TRUTH_STEP].tolist() if cols else []
    truth_events = ((row[0], 0, k, row) for k, row in enumerate(rows))
    frame_events = ((t, 1, k, msg) for k, (t, msg) in enumerate(frames))
    at = {c: i for i, c in enumerate(cols)}
    with foxglove.open_mcap(path, allow_overwrite=True, context=scene.context):
        for t, kind, _, item in heapq.merge(truth_events, frame_events):
            if kind == 0:
                scene.pose(item[at["x"]], item[at["y"]], item[at["psi"]], item[at["theta_a"]], t_s=t)
                scene.row("/ground_truth", dict(zip(cols, item, strict=True)), t_s=t)
            else:
                scene.message(item, t_s=t)


def _name(channel, schema) -> str | None:
    """The fishlink message a channel carries, or None."""
    if channel.topic.startswith("/fishlink/"):
        return channel.topic[len("/fishlink/"):].upper()
    if schema is not None and schema.encoding == "jsonschema" and schema.name.upper() in fishlink.MESSAGES:
        return schema.name.upper()  # a log written before the /fishlink/ topics
    return None


def read_frames(path: Path) -> list[tuple[float, str, dict]]:
    """Every fishlink frame in a log, in the order the host received them: (t, message name, fields)."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            name = _name(channel, schema)
            if name is not None:
                out.append((message.log_time / 1e9, name, json.loads(message.data)))
    return sorted(out, key=lambda m: m[0])  # stable: file order within a time


def read_mcap(path: Path) -> tuple[dict[str, np.ndarray], list[tuple[float, dict]], list[tuple[float, dict]]]:
    """(ground truth columns, [(t, telemetry fields)], [(t, heading-sample fields)])."""
    from mcap.reader import make_reader

    rows, telemetry, samples = [], [], []
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            t = message.log_time / 1e9
            if channel.topic == "/ground_truth":
                rows.append(json.loads(message.data))
                continue
            name = _name(channel, schema) or (_LEGACY_TOPICS.get(channel.topic) if channel.message_encoding == "json"
                                              else None)
            if name == "TELEMETRY":
                telemetry.append((t, json.loads(message.data)))
            elif name == "HEADING_SAMPLE":
                samples.append((t, json.loads(message.data)))
    if not rows:
        raise ValueError(f"{path}: no /ground_truth messages (not a crankfish log?)")
    truth = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    return truth, telemetry, samples


def read_track(path: str | Path) -> dict[str, np.ndarray]:
    """A track CSV (a run's NAME_truth.csv, or motion capture): its columns, at least t, x, y, psi; ValueError
    naming the file otherwise."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    if data.dtype.names is None or not {"t", "x", "y", "psi"} <= set(data.dtype.names) or not data.size:
        raise ValueError(f"{path}: a track needs the columns t, x, y, psi")
    return {name: np.atleast_1d(data[name]).astype(float) for name in data.dtype.names}


def read_csv(path: Path) -> tuple[dict[str, np.ndarray], list[tuple[float, dict]], list[tuple[float, dict]]]:
    """The same from a run's CSV files: NAME_truth.csv (given), NAME_telemetry.csv and NAME_events.csv beside
    it when present."""
    stem = path.name[:-len("_truth.csv")] if path.name.endswith("_truth.csv") else None
    if stem is None:
        raise ValueError(f"{path}: expected a NAME_truth.csv file written by sim run / demo")
    truth = read_track(path)
    telemetry, samples = [], []
    tel = path.with_name(f"{stem}_telemetry.csv")
    if tel.exists():
        with open(tel, newline="") as f:
            for row in csv.DictReader(f):
                t = float(row.pop("sim_time_s"))
                telemetry.append((t, {k: int(v) for k, v in row.items()}))
    events = path.with_name(f"{stem}_events.csv")
    if events.exists():
        with open(events, newline="") as f:
            for row in csv.DictReader(f):
                if row["message"] == "HEADING_SAMPLE":
                    samples.append((float(row["sim_time_s"]), {"seq": int(row["seq"]), **json.loads(row["fields"])}))
    return truth, telemetry, samples
