"""The rest of DYNAMIXEL Protocol 2.0, beside what the fish's master sends (firmware_py.dxl2): status packets
(what a servo answers), SYNC_WRITE, BULK_READ, the fast reads, REG_WRITE/ACTION, FACTORY_RESET, CLEAR, BACKUP and
raw instructions, and the fast-read reply checks. The golden vectors check all of it on MicroPython
(selftest_vectors), the fake HAL answers with it; the fish never imports it, since every function is heap on a
board. Allocation-free like the master's codec (selftest_heap).

    enc = FullEncoder()
    n = enc.status(1, 0, data, len(data))
"""

from firmware_py.dxl2 import Dxl2Receiver, InstructionEncoder, _check_int, i16, u32
from firmware_py.framing import crc16
from firmware_py.gen.dxl_consts import (
    BACKUP_KEY,
    BROADCAST_ID,
    CLEAR_KEY,
    INST_ACTION,
    INST_BULK_READ,
    INST_CLEAR,
    INST_CONTROL_TABLE_BACKUP,
    INST_FACTORY_RESET,
    INST_FAST_BULK_READ,
    INST_REG_WRITE,
    INST_STATUS,
    INST_SYNC_WRITE,
    MAX_ID,
)


class FullEncoder(InstructionEncoder):
    """Every Protocol 2.0 instruction, and status packets."""

    def reg_write(self, dxl_id, address, value, size):
        end = self._begin(dxl_id, INST_REG_WRITE)
        end = self._u16(end, address, "address")
        return self._finish(self._put(end, value, size, "value"))

    def raw(self, dxl_id, instruction, params, n):
        """Any instruction with raw parameters params[0:n] (framed, stuffed and CRC'd)."""
        _check_int(instruction, 0, 255, "instruction")
        return self._finish(self._copy(self._begin(dxl_id, instruction), params, n))

    def action(self, dxl_id):
        return self._finish(self._begin(dxl_id, INST_ACTION))

    def factory_reset(self, dxl_id, option):
        if option not in (0x01, 0x02, 0xFF):
            raise ValueError("option: must be 0x01, 0x02 or 0xFF")
        end = self._begin(dxl_id, INST_FACTORY_RESET)
        self.buf[end] = option
        return self._finish(end + 1)

    def _keyed(self, dxl_id, instruction, option, key):
        end = self._begin(dxl_id, instruction)
        b = self.buf
        b[end] = option
        for k in range(4):
            b[end + 1 + k] = key[k]
        return self._finish(end + 5)

    def clear(self, dxl_id):
        """CLEAR of the multi-turn count (option 0x01 + fixed key)."""
        return self._keyed(dxl_id, INST_CLEAR, 0x01, CLEAR_KEY)

    def backup(self, dxl_id, option):
        """CONTROL_TABLE_BACKUP: option 0x01 store, 0x02 restore."""
        if option not in (0x01, 0x02):
            raise ValueError("option: must be 0x01 (store) or 0x02 (restore)")
        return self._keyed(dxl_id, INST_CONTROL_TABLE_BACKUP, option, BACKUP_KEY)

    def fast_sync_read(self, address, length, ids, n):
        return self.sync_read(address, length, ids, n, True)

    def sync_write(self, address, size, ids, values, n):
        """SYNC_WRITE of one integer item of `size` bytes to ids[0:n] = values[0:n]."""
        end = self._begin(BROADCAST_ID, INST_SYNC_WRITE)
        end = self._u16(end, address, "address")
        end = self._u16(end, size, "length")
        if not isinstance(n, int) or n < 1 or n > len(ids) or n > len(values):
            raise ValueError("n: must be 1..len(ids)")
        b = self.buf
        for k in range(n):
            _check_int(ids[k], 0, MAX_ID, "ids")
            self._room(end, 1)
            b[end] = ids[k]
            end = self._put(end + 1, values[k], size, "values")
        return self._finish(end)

    def bulk_read(self, ids, addresses, lengths, n, fast=False):
        end = self._begin(BROADCAST_ID, INST_FAST_BULK_READ if fast else INST_BULK_READ)
        if not isinstance(n, int) or n < 1 or n > len(ids) or n > len(addresses) or n > len(lengths):
            raise ValueError("n: must be 1..len(ids)")
        b = self.buf
        for k in range(n):
            _check_int(ids[k], 0, MAX_ID, "ids")
            self._room(end, 5)
            b[end] = ids[k]
            end = self._u16(end + 1, addresses[k], "addresses")
            end = self._u16(end, lengths[k], "lengths")
        return self._finish(end)

    def fast_bulk_read(self, ids, addresses, lengths, n):
        return self.bulk_read(ids, addresses, lengths, n, True)

    def status(self, dxl_id, error, data, n):
        """A status packet (what a servo sends): error byte and data[0:n]."""
        end = self._begin(dxl_id, INST_STATUS, False)
        _check_int(error, 0, 255, "error")
        self._room(end, 1)
        self.buf[end] = error
        return self._finish(self._copy(end + 1, data, n))


class FullReceiver(Dxl2Receiver):
    """The master's receiver, with signed/u32 parameter reads and the fast-read reply checks."""

    def param_i16(self, k):
        return i16(self.packet, self.params_start + k)

    def param_u32(self, k):
        return u32(self.packet, self.params_start + k)

    def fast_block(self, k, data_len):
        """Offset in `packet` of block k's data in a Fast Sync Read reply where every block has data_len
        bytes; the block's error byte is at offset - 2 and its ID at offset - 1."""
        return 8 + k * (data_len + 4) + 2

    def fast_blocks_ok(self, data_lens, n_blocks):
        """True if the last packet is a fast-read reply with n_blocks blocks of data_lens[k] bytes whose
        running CRCs all match (the last block's CRC is the packet CRC, already checked)."""
        if self.instruction != INST_STATUS or self.id != BROADCAST_ID:
            return False
        total = 8 - 2
        for k in range(n_blocks):
            total += data_lens[k] + 4
        if total != self.params_start + self.params_len:
            return False
        p = self.packet
        off = 8
        crc = crc16(p, 0, off, 0)
        for k in range(n_blocks - 1):
            end = off + 2 + data_lens[k]
            crc = crc16(p, off, end, crc)
            if p[end] != (crc & 0xFF) or p[end + 1] != (crc >> 8):
                return False
            crc = crc16(p, end, end + 2, crc)
            off = end + 2
        return True
