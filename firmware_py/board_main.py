"""Copied to the board as main.py by `crankfish flash`: start the firmware with /board.json."""

from firmware_py.boot import run

run("/board.json")
