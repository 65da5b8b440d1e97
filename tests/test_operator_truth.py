"""What an operator sees is true (issue 36 item 13): the help names the fish's FREQ_MAX, the console answers in
the degrees it was asked in, a latched LINK_LOSS is never shown as a 100 % link, a load is never "-0 %", a missing
port is said once."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from host_sdk.cli import cli
from host_sdk.cli.base import status_line
from host_sdk.cli.console_cmd import ConsoleError, parse
from protocol import fishlink


class _Fish:
    """What status_line reads of a Fish."""

    def __init__(self, **telemetry):
        fields = {f[0]: 0 for f in fishlink.MESSAGES["TELEMETRY"]["fields"]}
        fields.update(voltage_mv=12500, **telemetry)
        self.last_telemetry = fishlink.decode_frame(fishlink.encode("TELEMETRY", seq=1, sender="FISH", **fields))
        self.heading_samples = []

    def link_quality(self):
        return {"received_share": 1.0, "lost": 0, "crc_errors": 0}


def test_the_frequency_help_names_the_fishs_freq_max_not_only_the_protocols_ceiling():
    out = CliRunner().invoke(cli, ["swim", "--help"]).output
    assert "FREQ_MAX" in out and "1 Hz by" in out and "0.0<x<=1.7" not in out


def test_the_console_says_a_theta2_out_of_range_in_degrees():
    with pytest.raises(ConsoleError, match=r"theta2: 200 deg is beyond \+-90 deg"):
        parse("turn 200")


def test_a_latched_link_loss_is_not_a_100_percent_link_and_no_load_is_minus_zero():
    line = status_line(_Fish(fault_flags=fishlink.ENUMS["FAULT"]["LINK_LOSS"], mode=4, load1_permille=-1,
                             load2_permille=0))
    assert "link LOST (the fish's LINK_LOSS" in line and "link 100 %" not in line
    assert "-0 %" not in line and "-0/" not in line and "loads   0/  0 %" in line, line
    assert "link 100 %" in status_line(_Fish())


def test_a_missing_port_is_said_once(tmp_path):
    result = CliRunner().invoke(cli, ["status", "--port", str(tmp_path / "ttyNOPE")])
    assert result.exit_code != 0 and result.output.count("No such file or directory") == 1, result.output
    assert "[Errno" not in result.output
