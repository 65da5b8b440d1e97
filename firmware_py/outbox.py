"""What the fish sends on the host link: frames through one encoder (FLAGS says they come from the fish),
command acknowledgements, and STATUS_TEXT at a bounded rate (an event storm, or a hostile host provoking
refusals, cannot fill the link: texts beyond TEXTS_PER_S in a second are dropped and counted)."""

from firmware_py.fishlink import LinkEncoder, set_text
from firmware_py.gen import fishlink_msgs as fl

TEXTS_PER_S = 8


class Outbox:
    def __init__(self, port):
        self.port = port
        self.enc = LinkEncoder(from_fish=True)
        self.m_ack = fl.CommandAck()
        self.m_text = fl.StatusText()
        self.texts_left = TEXTS_PER_S
        self.texts_dropped = 0
        self._refill_ms = 0
        self.frames_sent = 0
        self.acks_sent = 0  # (a frame whose state was taken before an ACK is taken again: TelemetryPublisher)

    def send(self, msg):
        self.port.send(self.enc.encode(msg))
        self.frames_sent += 1

    def tick(self, step_ms):
        """Once a cycle: the text budget comes back every second."""
        self._refill_ms += step_ms
        if self._refill_ms >= 1000:
            self._refill_ms = 0
            self.texts_left = TEXTS_PER_S

    def text(self, severity, message):
        """A STATUS_TEXT (cut to 50 characters); False if the rate limit dropped it (never one of severity
        CRITICAL or worse: those are the fish's own faults, each latched once)."""
        if self.texts_left <= 0 and severity > fl.SEVERITY_CRITICAL:
            self.texts_dropped += 1
            return False
        self.texts_left -= 1
        self.m_text.severity = severity
        set_text(self.m_text.text, message[:50])
        self.send(self.m_text)
        return True

    def ack(self, token, request_id, command, result, reason, detail=""):
        self.acks_sent += 1
        a = self.m_ack
        a.token, a.request_msg_id, a.command, a.result, a.reason = token, request_id, command, result, reason
        set_text(a.detail, detail[:40])
        self.send(a)
