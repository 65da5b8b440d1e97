"""PARAM_GET, PARAM_SET, PARAM_LIST and PARAM_STORE: the parameter table on the host link. A set is
acknowledged and answered with the value actually stored; a list is streamed two values a cycle."""

from firmware_py.fishlink import get_text, set_text
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.units import to_milli

PER_CYCLE = 2  # PARAM_VALUE frames sent per cycle while a list is streaming
LISTS_QUEUED = 4  # PARAM_LISTs that wait for the one streaming (a second one cut the first short: 6 of 21 values)


class ParamServer:
    def __init__(self, outbox, params):
        self.outbox = outbox
        self.params = params
        self.m_val = fl.ParamValue()
        self._queue = -1  # next index to send for PARAM_LIST, or -1
        self._token = 0
        self._waiting = []  # the tokens of the lists that wait, in order

    def _index(self, index, name_field):
        if index >= 0:
            return index if index < len(self.params) else -1
        name = get_text(name_field)
        return -1 if name is None else self.params.find(name)

    def send_value(self, k, token):
        name, kind, value, lo, hi, default, unit = self.params.describe(k)
        m = self.m_val
        m.token, m.index, m.count, m.type = token, k, len(self.params), kind
        set_text(m.name, name)
        m.value_milli = to_milli(value)
        m.min_milli = to_milli(lo)
        m.max_milli = to_milli(hi)
        m.default_milli = to_milli(default)
        set_text(m.unit, unit[:8])
        self.outbox.send(m)

    def on_get(self, g):
        k = self._index(g.index, g.name)
        if k < 0:
            self.outbox.ack(g.token, fl.ParamGet.MSG_ID, 0, fl.RESULT_REJECTED, fl.REASON_UNKNOWN_PARAM,
                            "unknown parameter")
            return
        self.send_value(k, g.token)

    def on_set(self, s, writable):
        rid = fl.ParamSet.MSG_ID
        if not writable:
            self.outbox.ack(s.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_SPEC_MISMATCH,
                            "host speaks another fishlink spec")
            return
        k = self._index(s.index, s.name)
        if k < 0:
            self.outbox.ack(s.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_UNKNOWN_PARAM, "unknown parameter")
            return
        try:
            self.params.set_milli(k, s.value_milli)
        except ValueError as exc:
            self.outbox.ack(s.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, str(exc)[:40])
            return
        self.outbox.ack(s.token, rid, 0, fl.RESULT_ACCEPTED, fl.REASON_NONE, self.params.describe(k)[0])
        self.send_value(k, s.token)

    def on_list(self, m):
        """Stream the table under m.token; while another list streams, after it (LISTS_QUEUED at most: a host
        asking more often than that is answered for its latest ones)."""
        if self._queue < 0:
            self._token = m.token
            self._queue = 0
            return
        if len(self._waiting) == LISTS_QUEUED:
            self._waiting.pop(0)
        self._waiting.append(m.token)

    def on_store(self, s, writable):
        rid = fl.ParamStore.MSG_ID
        if not writable:
            self.outbox.ack(s.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_SPEC_MISMATCH,
                            "host speaks another fishlink spec")
            return
        try:
            if s.action == fl.PARAM_ACTION_SAVE:
                self.params.save()
            elif s.action == fl.PARAM_ACTION_LOAD:
                self.params.reload()
                for line in self.params.load_errors:
                    self.outbox.text(fl.SEVERITY_ERROR, line)
            elif s.action == fl.PARAM_ACTION_RESET_DEFAULTS:
                self.params.reset()
            else:
                self.outbox.ack(s.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, "action")
                return
        except OSError as exc:
            self.outbox.ack(s.token, rid, 0, fl.RESULT_FAILED, fl.REASON_STORAGE_ERROR, str(exc)[:40])
            return
        self.outbox.ack(s.token, rid, 0, fl.RESULT_ACCEPTED, fl.REASON_NONE, "parameters stored")

    def tick(self):
        """Stream the pending PARAM_LIST answer."""
        if self._queue < 0:
            return
        for _ in range(PER_CYCLE):
            self.send_value(self._queue, self._token)
            self._queue += 1
            if self._queue >= len(self.params):
                self._queue = -1
                if self._waiting:
                    self._token = self._waiting.pop(0)
                    self._queue = 0
                return
