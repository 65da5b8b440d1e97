"""crankfish firmware: MicroPython-compatible control loop, codecs and drivers for the robotic fish."""

__version__ = "0.1.0"
