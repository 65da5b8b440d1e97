"""Issue 36 item 11, the smaller defects: the signing state is not written on every command, a frame cut inside
its signature does not swallow the next, PARAM_LISTs in a row are each answered whole, params.list() leaves
nothing behind."""

from __future__ import annotations

import host_sdk
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.hal import fake
from firmware_py.link_auth import PERSIST_MIN_MS, LinkAuth
from hil_sim.sil import LockstepSil
from protocol import fishlink

KEY = bytes(range(1, 33))


class _Store:
    def __init__(self):
        self.saves = 0

    def load(self):
        return None, None

    def save(self, values):
        self.saves += 1

    def describe(self):
        return "crankfish_link.json"


class _Outbox:
    class enc:  # noqa: N801 - LinkAuth sets enc.signer
        signer = None

    def text(self, severity, message):
        pass


def test_the_signing_state_is_saved_once_a_second_not_at_every_command():
    """A keyed fish rewrote crankfish_link.json at every admitted command: a flash write in the cycle each
    (a UI sending ten SWIMs a second wore the flash). Now the first at once, then at most every PERSIST_MIN_MS."""
    store = _Store()
    auth = LinkAuth(fake.FakeKeyFile(KEY), store, _Outbox())
    auth.load()
    host = fishlink.Signer(KEY, link_id=1)
    admitted = 0
    for k in range(30):  # three seconds of ten commands a second, 10 ms cycles between
        frame = bytearray(fishlink.encode("COMMAND", seq=k, signer=host, token=k, command="SWIM", freq_mhz=1000))
        admitted += auth.admit(frame, 0, len(frame), True, fl.Command.MSG_ID)
        for _ in range(10):
            auth.tick(10)
    assert admitted == 30
    assert 3 <= store.saves <= 4 and PERSIST_MIN_MS == 1000  # was 30
    assert not auth.dirty  # the last ones saved too


def test_a_signed_frame_cut_inside_its_signature_does_not_swallow_the_next(tmp_path):
    with LockstepSil(tmp_path, fish_key=KEY, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:
        sil.run_until(1.2)
        cut = sil.host_frame("COMMAND", token=1, command="SWIM", freq_mhz=1000)[:-5]  # 5 bytes of its MAC lost
        sil.send(cut + sil.host_frame("COMMAND", token=2, command="SWIM", freq_mhz=1000))
        sil.run_until(2.0)
        acks = {m.token: m for m in sil.messages("COMMAND_ACK")}
    assert 1 not in acks and acks[2].result == 0


def test_param_lists_in_a_row_are_each_answered_whole_and_leave_nothing_behind():
    """Two PARAM_LISTs 30 ms apart: the first got 6 of 21 values (the second restarted the stream); and
    params.list() left its PARAM_VALUEs in the SDK's reply queue."""
    with host_sdk.connect("sim://") as fish:
        first, second = 101, 102
        fish.link.send("PARAM_LIST", token=first)
        fish.wait(0.03)
        fish.link.send("PARAM_LIST", token=second)
        fish.wait(1.0)
        got = {first: set(), second: set()}
        for m in fish._replies:
            if m.token in got:
                got[m.token].add(m.index)
        count = fish.params.list()  # the SDK's own, after them
        assert got[first] == got[second] == set(range(len(count)))
        fish._replies = [m for m in fish._replies if m.token not in got]
        assert not fish._replies  # list() took its own values with it
