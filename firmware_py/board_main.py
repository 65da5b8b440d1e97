"""Copied to the board as main.py by `crankfish flash`: start the firmware with board.json. Paths are relative
to the folder main.py runs in, where mpremote copies (":board.json" is /flash/board.json on an STM32, /board.json
on an RP2040 or ESP32)."""

from firmware_py.boot import run

run("board.json")
