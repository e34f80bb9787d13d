"""EMCY producer of one emulated device, with its error register (0x1001)."""

from __future__ import annotations

from collections.abc import Callable

import can

# CiA 301 emergency error codes
EMCY_ERROR_RESET = 0x0000
EMCY_HEARTBEAT_ERROR = 0x8130        # life guard or heartbeat error
EMCY_PROTOCOL_ERROR = 0x8200         # here: an RPDO set-point outside its signal's range
EMCY_PDO_LENGTH_SHORT = 0x8210       # PDO not processed: too short
EMCY_PDO_LENGTH_LONG = 0x8220        # PDO length exceeded
EMCY_SYNC_LENGTH = 0x8240            # unexpected SYNC data length
EMCY_RPDO_TIMEOUT = 0x8250           # RPDO deadline missed
ERROR_REGISTER_GENERIC = 0x01
ERROR_REGISTER_COMMUNICATION = 0x10


class EmcyProducer:
    """Sends EMCY frames and keeps the error register; `clear` sends the error reset (code 0)."""

    def __init__(self, make_frame: Callable[[int, int], can.Message], send: Callable[[can.Message], object]) -> None:
        self._make_frame = make_frame
        self._send = send
        self.error_register = 0
        self.active: list[int] = []
        self.sent = 0

    def signal(self, code: int, register_bits: int = ERROR_REGISTER_COMMUNICATION) -> None:
        self.error_register |= ERROR_REGISTER_GENERIC | register_bits
        self.active.append(code)
        self._emit(code)

    def clear(self) -> None:
        """Every error gone: error register 0 and one error-reset EMCY (none when nothing was active)."""
        if not self.active:
            return
        self.active.clear()
        self.error_register = 0
        self._emit(EMCY_ERROR_RESET)

    def _emit(self, code: int) -> None:
        self._send(self._make_frame(code, self.error_register))
        self.sent += 1
