"""NMT slave of one emulated device (CiA 301 state machine, without the bus)."""

from __future__ import annotations

from enum import Enum

from drivers.protocol import NmtCommand, NmtState


class NmtReset(Enum):
    NONE = "none"
    NODE = "node"                    # application reset: every object to its power-on value
    COMMUNICATION = "communication"  # 0x1000-0x1FFF to their power-on values


class NmtSlave:
    """State of one node: boot-up, then pre-operational (or operational when self-starting)."""

    def __init__(self, node_id: int, self_starting: bool = False) -> None:
        self.node_id = node_id
        self.self_starting = self_starting
        self.state = NmtState.PRE_OPERATIONAL

    @property
    def operational(self) -> bool:
        return self.state is NmtState.OPERATIONAL

    @property
    def stopped(self) -> bool:
        return self.state is NmtState.STOPPED

    def addressed(self, node: int) -> bool:
        return node in (0, self.node_id)

    def boot(self) -> None:
        """After power-on or a reset (the caller sends the boot-up message)."""
        self.state = NmtState.OPERATIONAL if self.self_starting else NmtState.PRE_OPERATIONAL

    def command(self, command: int) -> NmtReset:
        """Apply an NMT command addressed to this node; says which reset (if any) the caller must do."""
        if command == NmtCommand.START:
            self.state = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.state = NmtState.STOPPED
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.state = NmtState.PRE_OPERATIONAL
        elif command == NmtCommand.RESET_NODE:
            return NmtReset.NODE
        elif command == NmtCommand.RESET_COMMUNICATION:
            return NmtReset.COMMUNICATION
        return NmtReset.NONE

    def communication_error(self, behaviour: int) -> None:
        """CiA 301 0x1029:01 on a communication error: 0 pre-operational (from operational), 1 none, 2 stopped."""
        if behaviour == 0 and self.state is NmtState.OPERATIONAL:
            self.state = NmtState.PRE_OPERATIONAL
        elif behaviour == 2:
            self.state = NmtState.STOPPED
