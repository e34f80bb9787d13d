"""The EDS files against the DBC: same cyclic frames (COB-IDs, mapped objects, bit lengths), mandatory objects."""

from __future__ import annotations

import pytest

from drivers import catalogue
from drivers.catalogue import TPDO_MESSAGES
from drivers.eds import (
    RPDO1_COMM,
    RPDO1_MAP,
    TPDO1_COMM,
    TPDO1_MAP,
    default,
    device_type,
    eds_path,
    load_od,
    pdo_mapping,
)
from drivers.protocol import CanProtocol, NodeIds

# Which object each DBC signal is (the EDS says how it is mapped; the DBC how bus monitors decode it).
SIGNAL_OBJECTS = {
    "Encoder_Position": {"Position": (0x6004, 0), "SyncCounter": (0x2000, 0)},
    "Pressures": {"PressureA": (0x7130, 1), "PressureB": (0x7130, 2), "PressureSupply": (0x7130, 3),
                  "SyncCounter": (0x2000, 0)},
    "ValveA_Status": {"StatusWord": (0x6041, 0), "SpoolActual": (0x6301, 1), "SyncCounter": (0x2000, 0)},
    "ValveB_Status": {"StatusWord": (0x6041, 0), "SpoolActual": (0x6301, 1), "SyncCounter": (0x2000, 0)},
    "ValveA_Setpoint": {"ControlWord": (0x6040, 0), "Setpoint": (0x6300, 1)},
    "ValveB_Setpoint": {"ControlWord": (0x6040, 0), "Setpoint": (0x6300, 1)},
}
TPDO = TPDO_MESSAGES
RPDO = {"valve_a": "ValveA_Setpoint", "valve_b": "ValveB_Setpoint"}
MANDATORY = (0x1000, 0x1001, 0x1017, 0x1018, 0x1029, TPDO1_COMM, TPDO1_MAP)
NODES = NodeIds(rig=0x05, encoder=0x11, pressures=0x22, valve_a=0x33, valve_b=0x34)   # not the DBC's defaults


def dbc_layout(protocol: CanProtocol, message: str) -> list[tuple[int, int, int]]:
    """(index, subindex, bits) in frame order, from the DBC's signals (contiguous from bit 0)."""
    codec = protocol.codec(message)
    layout, bit = [], 0
    for signal in sorted(codec.signals, key=lambda s: s.start_bit):
        assert signal.start_bit == bit, f"{message}.{signal.name}: gap or overlap in the DBC"
        layout.append((*SIGNAL_OBJECTS[message][signal.name], signal.length))
        bit += signal.length
    assert bit == 8 * codec.length, f"{message}: DLC {codec.length} but {bit} bits mapped"
    return layout


@pytest.mark.parametrize("role", list(TPDO))
def test_tpdo_mapping_and_cob_id_equal_the_dbc(role: str) -> None:
    protocol = CanProtocol(NODES)
    od = load_od(eds_path(role), getattr(NODES, role))
    assert pdo_mapping(od, TPDO1_MAP) == dbc_layout(protocol, TPDO[role])
    assert default(od, TPDO1_COMM, 1) == protocol.frame_id[TPDO[role]]
    assert default(od, TPDO1_COMM, 2) == protocol.sync_divider(TPDO[role])   # the DBC's TransmissionType


@pytest.mark.parametrize("role", list(RPDO))
def test_rpdo_mapping_and_cob_id_equal_the_dbc(role: str) -> None:
    protocol = CanProtocol(NODES)
    od = load_od(eds_path(role), getattr(NODES, role))
    assert pdo_mapping(od, RPDO1_MAP) == dbc_layout(protocol, RPDO[role])
    assert default(od, RPDO1_COMM, 1) == protocol.frame_id[RPDO[role]]


@pytest.mark.parametrize("role", list(TPDO))
def test_every_device_has_the_mandatory_objects_and_its_profile(role: str) -> None:
    od = load_od(eds_path(role), 0x10)
    for index in MANDATORY:
        assert index in od, f"{role}: {index:#06x} missing"
    if role.startswith("valve"):
        assert 0x1016 in od and RPDO1_COMM in od and RPDO1_MAP in od and 5 in od[RPDO1_COMM]
    profile = int(catalogue.default_driver(role).removeprefix("cia"))
    assert device_type(od) & 0xFFFF == profile
    assert od[0x1018][2].default == int(str(profile), 16)    # product code 0x0406: the profile number
    for index, sub, bits in pdo_mapping(od, TPDO1_MAP):
        var = od[index] if sub == 0 and not hasattr(od[index], "subindices") else od[index][sub]
        assert len(var) == bits, f"{role}: {index:#06x}:{sub} is {len(var)} bits, mapped as {bits}"


def test_a_broken_eds_is_one_line(tmp_path) -> None:
    bad = tmp_path / "bad.eds"
    bad.write_text("[1000]\nParameterName=x\n")
    with pytest.raises(ValueError) as error:
        load_od(bad, 1)
    assert "\n" not in str(error.value) and "bad.eds" in str(error.value)
