"""The host-link server: reads the link incrementally (one read, then every frame it completed, then the next
read) up to RX_BUDGET bytes a cycle, so garbage at full line rate costs bounded time and never fills a buffer;
routes the host's messages to the command handler and the parameter server.

Only valid frames from the host keep the link alive (FLAGS says who sent a frame: the fish's own frames
echoed back are dropped and counted). A HEARTBEAT with another spec hash marks the host as speaking another
spec: until a matching one comes, its frames do not keep the link alive and every command but STOP, and every
parameter write, is refused with REASON_SPEC_MISMATCH. With a signing key (link_auth) only admitted frames, signed
and fresh, are acted on or keep the link alive."""

from firmware_py.fishlink import LinkReceiver
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.link_auth import BAD_SIGNATURE
from firmware_py.timebase import age_add

RX_BUDGET = 2048  # bytes a cycle: 205 kB/s at 100 Hz, more than a 921600 baud UART carries


class LinkServer:
    def __init__(self, port, outbox, commands, param_server, auth):
        self.port = port
        self.auth = auth
        self.outbox = outbox
        self.commands = commands
        self.param_server = param_server
        self.rx = LinkReceiver(from_fish=False)
        self.host_silent_ms = 0
        self.host_seen = False
        self.spec_ok = True
        self.bytes_in = 0
        self.handler_errors = 0  # host frames whose handling raised (each dropped and reported)
        self.m_cmd = fl.Command()
        self.m_get = fl.ParamGet()
        self.m_set = fl.ParamSet()
        self.m_list = fl.ParamList()
        self.m_store = fl.ParamStore()
        self.m_hb = fl.Heartbeat()
        self.m_key = fl.KeySet()

    def poll(self, step_ms):
        """Everything the host sent since the last cycle (up to RX_BUDGET bytes)."""
        self.host_silent_ms = age_add(self.host_silent_ms, step_ms)
        rx = self.rx
        port = self.port
        left = RX_BUDGET
        while left > 0:
            n = rx.fill(port)
            if not n and rx.w == rx.r:
                break  # nothing came, nothing held (most cycles)
            mid = rx.poll_message()
            while mid >= 0:
                self._dispatch(mid)
                mid = rx.poll_message()
            if not n:
                break
            self.bytes_in += n
            left -= n

    def _dispatch(self, mid):
        """One host frame handled; an exception its handling raises (a bug a frame found) is counted, reported
        and the frame dropped: no frame from outside takes the loop down."""
        try:
            self._handle(mid)
        except Exception as exc:  # noqa: BLE001
            self.handler_errors = (self.handler_errors + 1) & 0xFFFF
            self.outbox.text(fl.SEVERITY_ERROR, "frame " + str(mid) + " dropped: " + type(exc).__name__)

    def _handle(self, mid):
        rx = self.rx
        if not self.auth.admit(rx.buf, rx.frame_start, rx.frame_len, rx.signed, mid):
            if rx.signed and self.auth.last_refused == BAD_SIGNATURE:
                rx.unread_signature()
            return
        if mid == fl.Heartbeat.MSG_ID:
            hb = rx.decode_into(self.m_hb)
            ok = hb.spec_hash_hi == fl.SPEC_HASH_HI and hb.spec_hash_lo == fl.SPEC_HASH_LO
            if ok != self.spec_ok:
                self.spec_ok = ok
                if ok:
                    self.outbox.text(fl.SEVERITY_NOTICE, "host spec matches again: commands accepted")
                else:
                    self.outbox.text(fl.SEVERITY_WARNING, "host speaks fishlink " + str(hb.spec_version_major) + "."
                                     + str(hb.spec_version_minor) + " (other hash): commands refused")
        if self.spec_ok:
            self.host_silent_ms = 0
            self.host_seen = True
        if mid == fl.Command.MSG_ID:
            self.commands.on_command(rx.decode_into(self.m_cmd), self.spec_ok)
        elif mid == fl.ParamGet.MSG_ID:
            self.param_server.on_get(rx.decode_into(self.m_get))
        elif mid == fl.ParamSet.MSG_ID:
            self.param_server.on_set(rx.decode_into(self.m_set), self.spec_ok)
        elif mid == fl.ParamList.MSG_ID:
            self.param_server.on_list(rx.decode_into(self.m_list))
        elif mid == fl.ParamStore.MSG_ID:
            self.param_server.on_store(rx.decode_into(self.m_store), self.spec_ok)
        elif mid == fl.KeySet.MSG_ID:
            self.auth.key_set(rx.decode_into(self.m_key), self.spec_ok)

    def discarded(self):
        """Bytes thrown away: garbage, false headers, bad CRCs, frames from the fish itself."""
        return self.rx.garbage_bytes
