"""A live Foxglove view of a fish: a foxglove-sdk WebSocket server publishing protocol.foxglove_scene's channels
(open ws://HOST:PORT in Foxglove, with host_sdk/foxglove_layout.json as the layout).

    live = FoxgloveLive.start("127.0.0.1:8765")
    live.attach(fish)         # every message the Fish client handles is published; the pose with each telemetry
    ...
    live.close()

The pose is the plant's ground truth for a simulated fish (sim://), else dead-reckoned from telemetry (heading,
measured tail-beat frequency): a real fish has no position sensor.
"""

from __future__ import annotations

import threading
from typing import Any

from protocol import fishlink
from protocol.foxglove_scene import DeadReckoning, FishScene

DEFAULT_PORT = 8765
LAYOUT = "host_sdk/foxglove_layout.json"


def parse_address(text: str) -> tuple[str, int]:
    """'[HOST:]PORT' as (host, port); ValueError naming what is wrong. Host defaults to 127.0.0.1."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = "127.0.0.1"
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"{text!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"{text!r}: port {port} is not 0..65535")
    return host, port


class FoxgloveLive:
    """A Foxglove WebSocket server with the fish's channels; thread-safe feeding."""

    def __init__(self, server: Any, scene: FishScene, host: str = "127.0.0.1"):
        self.server = server
        self.host = host
        self.scene = scene
        self._lock = threading.Lock()
        self._reckoning = DeadReckoning()

    @classmethod
    def start(cls, address: str, name: str = "crankfish") -> FoxgloveLive:
        """Listen on '[HOST:]PORT' (port 0: any free one; see .port). ValueError for a bad address, OSError if
        it cannot listen there."""
        import foxglove

        host, port = parse_address(address)
        scene = FishScene()
        try:
            server = foxglove.start_server(name=name, host=host, port=port, context=scene.context)
        except Exception as exc:  # foxglove-sdk raises its own error type for a port in use
            raise OSError(f"cannot start the Foxglove server on {host}:{port}: {exc}") from None
        return cls(server, scene, host)

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{'127.0.0.1' if self.host in ('0.0.0.0', '') else self.host}:{self.port}"

    def message(self, msg: fishlink.Message, t_s: float | None = None) -> None:
        with self._lock:
            self.scene.message(msg, t_s)

    def pose(self, x_m: float, y_m: float, psi_rad: float, tail_rad: float = 0.0, t_s: float | None = None) -> None:
        with self._lock:
            self.scene.pose(x_m, y_m, psi_rad, tail_rad, t_s)

    def attach(self, fish: Any) -> None:
        """Publish every message `fish` (a host_sdk.Fish) handles from now on, and its pose at each telemetry."""
        sim = getattr(fish.link, "sim", None)
        plant = getattr(sim, "plant", None)

        def on_message(msg: fishlink.Message) -> None:
            self.message(msg)
            if msg.name != "TELEMETRY":
                return
            if plant is not None:
                _, x, y, psi, tail = plant.pose()
                self.pose(x, y, psi, tail)
            else:
                x, y, psi = self._reckoning.update(msg)
                self.pose(x, y, psi)

        for name, spec in fishlink.MESSAGES.items():
            if spec.get("from") in ("fish", "both"):
                fish.on(name, on_message)

    def close(self) -> None:
        self.server.stop()


def layout_json() -> str:
    """The Foxglove layout shipped as host_sdk/foxglove_layout.json (foxglove-sdk's layout builder): the 3D view
    following the fish, heading against target, motor loads, the log. `python -m host_sdk.live` rewrites it."""
    import json

    import foxglove.layouts as fl

    def series(path: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(value=path, label=label)

    three_d = fl.ThreeDeePanel(title="fish", config=fl.ThreeDeeConfig(follow_tf="fish"))
    heading = fl.PlotPanel(title="heading (mrad)", config=fl.PlotConfig(paths=[
        series("/fishlink/telemetry.heading_mrad", "heading"),
        series("/fishlink/heading_sample.target_mrad", "target"),
        series("/fishlink/heading_sample.heading_mrad", "heading at theta1 = 0")]))
    loads = fl.PlotPanel(title="motor loads (permille)", config=fl.PlotConfig(paths=[
        series("/fishlink/telemetry.load1_permille", "motor 1"),
        series("/fishlink/telemetry.load2_permille", "motor 2")]))
    beat = fl.PlotPanel(title="tail beat (mHz)", config=fl.PlotConfig(paths=[
        series("/fishlink/telemetry.freq_mhz", "commanded"),
        series("/fishlink/telemetry.freq_meas_mhz", "achieved")]))
    log = fl.LogPanel(title="fish log", config=fl.LogConfig(topic_to_render="/log"))
    plots = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=1, content=heading),
                                                          fl.SplitItem(proportion=1, content=loads),
                                                          fl.SplitItem(proportion=1, content=beat)])
    left = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=3, content=three_d),
                                                         fl.SplitItem(proportion=1, content=log)])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=left), fl.SplitItem(proportion=2, content=plots)]))
    return json.dumps(json.loads(layout.to_json()), indent=1) + "\n"


if __name__ == "__main__":
    from pathlib import Path

    Path(__file__).with_name("foxglove_layout.json").write_text(layout_json())
