"""EDS files of the rig's CANopen devices, read with the `canopen` library.

drivers/*.eds describe the devices the emulator impersonates (and that a
catalogue device replaces): object dictionary, identity, PDO mapping. The
cyclic frames themselves stay in drivers/rig.dbc (tests/drivers/test_eds.py
checks that both say the same).
"""

from __future__ import annotations

from pathlib import Path

import canopen
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

from drivers import catalogue

TPDO1_COMM, TPDO1_MAP, RPDO1_COMM, RPDO1_MAP = 0x1800, 0x1A00, 0x1400, 0x1600

MappedObject = tuple[int, int, int]    # (index, subindex, bits)


def eds_path(role: str, override: str | Path | None = None, driver: str | None = None) -> Path:
    """The EDS of a role: the given file, else its driver's (drivers.catalogue; None: the role's default)."""
    if override is not None:
        return Path(override)
    return catalogue.driver(role, driver or catalogue.default_driver(role)).eds_path


def load_od(path: str | Path, node_id: int) -> ObjectDictionary:
    """The object dictionary of an EDS/DCF for one node id; ValueError with one line if unreadable."""
    try:
        return canopen.import_od(str(path), node_id)
    except (OSError, ValueError, KeyError) as error:
        raise ValueError(f"cannot read EDS {path}: {error}") from None
    except Exception as error:  # configparser and canopen raise several kinds for a malformed file
        raise ValueError(f"cannot read EDS {path}: {type(error).__name__}: {error}") from None


def variable(od: ObjectDictionary, index: int, subindex: int = 0) -> ODVariable:
    entry = od[index]
    if isinstance(entry, (ODRecord, ODArray)):
        return entry[subindex]
    return entry


def default(od: ObjectDictionary, index: int, subindex: int = 0) -> int:
    var = variable(od, index, subindex)
    value = var.value if var.value is not None else var.default
    if not isinstance(value, int):
        raise ValueError(f"EDS entry {index:#06x}:{subindex} has no integer value (got {value!r})")
    return value


def pdo_mapping(od: ObjectDictionary, map_index: int) -> list[MappedObject]:
    """The mapped objects of one PDO mapping record (its power-on values)."""
    count = default(od, map_index, 0)
    mapped = []
    for sub in range(1, count + 1):
        entry = default(od, map_index, sub)
        mapped.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
    return mapped


def device_type(od: ObjectDictionary) -> int:
    return int(default(od, 0x1000))


def object_name(od: ObjectDictionary | None, index: int, subindex: int = 0) -> str:
    """'0x1017 Producer heartbeat time' or '0x1400:05 Event timer (deadline)'."""
    if od is None:
        return f"{index:#06x}:{subindex:02x}"
    try:
        var = variable(od, index, subindex)
    except KeyError:
        var = None
    where = f"{index:#06x}" if not isinstance(od.get(index), (ODRecord, ODArray)) else f"{index:#06x}:{subindex:02x}"
    return f"{where} {var.name}" if var is not None else where
