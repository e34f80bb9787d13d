"""Vector BLF frames in bulk, into python-can's BLFWriter's file.

BLFWriter.on_message_received packs three structs per frame (about 3 us a frame). Every object
it writes for a classic frame has a fixed size (a CAN_MESSAGE, or a CAN_ERROR_EXT for an error
frame), so here the objects of a block of frames are one numpy structured array. The stream of
objects is cut into log containers of BLFWriter.max_container_size bytes, each compressed at
its compression_level, exactly as its buffer is flushed; BLFWriter.stop() then writes the
file header from the counts and times set here. Same bytes as python-can's writer
(tests/traces/test_bulk_writers.py).
"""

from __future__ import annotations

import zlib

import numpy as np
from can.io.blf import (
    CAN_ERROR_EXT,
    CAN_ERROR_EXT_STRUCT,
    CAN_MESSAGE,
    CAN_MSG_EXT,
    CAN_MSG_STRUCT,
    DIR,
    LOG_CONTAINER,
    LOG_CONTAINER_STRUCT,
    NO_COMPRESSION,
    OBJ_HEADER_BASE_STRUCT,
    OBJ_HEADER_V1_STRUCT,
    REMOTE_FLAG,
    TIME_ONE_NANS,
    ZLIB_DEFLATE,
    BLFWriter,
)
from can.util import len2dlc

from logs.reader import Frames
from logs.schema import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX

# OBJ_HEADER_BASE_STRUCT then OBJ_HEADER_V1_STRUCT, as BLFWriter._add_object packs them
_OBJECT_HEADER = [("signature", "S4"), ("header_size", "<u2"), ("header_version", "<u2"), ("object_size", "<u4"),
                  ("object_type", "<u4"), ("time_flags", "<u4"), ("client_index", "<u2"), ("object_version", "<u2"),
                  ("timestamp_ns", "<u8")]
_DATA_BYTES = 8   # CAN_MSG_STRUCT's and CAN_ERROR_EXT_STRUCT's "8s": shorter data is padded, longer cut
CAN_MESSAGE_DTYPE = np.dtype(_OBJECT_HEADER + [  # CAN_MSG_STRUCT
    ("channel", "<u2"), ("flags", "u1"), ("dlc", "u1"), ("arbitration_id", "<u4"), ("data", "u1", _DATA_BYTES)])
CAN_ERROR_DTYPE = np.dtype(_OBJECT_HEADER + [  # CAN_ERROR_EXT_STRUCT
    ("channel", "<u2"), ("length", "<u2"), ("flags", "<u4"), ("ecc", "u1"), ("position", "u1"), ("dlc", "u1"),
    ("pad", "u1"), ("frame_length", "<u4"), ("arbitration_id", "<u4"), ("flags_ext", "<u2"), ("pad2", "<u2"),
    ("data", "u1", _DATA_BYTES)])
_HEADER_SIZE = OBJ_HEADER_BASE_STRUCT.size + OBJ_HEADER_V1_STRUCT.size


def matches_python_can() -> bool:
    """Whether these dtypes are the objects python-can packs (its padding, len(data) % 4, is then none)."""
    return (CAN_MESSAGE_DTYPE.itemsize == _HEADER_SIZE + CAN_MSG_STRUCT.size
            and CAN_ERROR_DTYPE.itemsize == _HEADER_SIZE + CAN_ERROR_EXT_STRUCT.size
            and CAN_MSG_STRUCT.size % 4 == CAN_ERROR_EXT_STRUCT.size % 4 == 0)


class BlfBulk:
    """Writes frames, block by block, into a fresh BLFWriter (that has written nothing yet)."""

    def __init__(self, writer: BLFWriter, first_timestamp: float) -> None:
        self.writer = writer
        # BLFWriter keeps its start to the millisecond (truncated) and stamps objects in ns after it
        self.start = int(first_timestamp * 1000) / 1000
        writer.start_timestamp = self.start
        self._pending = b""   # objects not yet in a full container

    def write(self, frames: Frames, rows: np.ndarray) -> None:
        if not len(rows):
            return
        stream = self._pending + self._objects(frames, rows)
        size = self.writer.max_container_size
        full = len(stream) // size
        view = memoryview(stream)
        for k in range(full):
            self._container(view[k * size : (k + 1) * size])
        self._pending = stream[full * size :]
        self.writer.object_count += len(rows)
        self.writer.stop_timestamp = float(frames.timestamp_s[rows[-1]])

    def finish(self) -> None:
        """The last, partial container; BLFWriter.stop() then writes the header."""
        if self._pending:
            self._container(memoryview(self._pending))
            self._pending = b""

    def _objects(self, frames: Frames, rows: np.ndarray) -> bytes:
        flags = frames.flags[rows]
        error = (flags & FLAG_ERROR) != 0
        arbitration_id = frames.arbitration_id[rows].astype(np.uint32) | np.where(
            flags & FLAG_EXTENDED, np.uint32(CAN_MSG_EXT), np.uint32(0))
        stamps = np.maximum(((frames.timestamp_s[rows] - self.start) * 1e9).astype(np.int64), 0)
        data = frames.payload_matrix(rows, _DATA_BYTES)
        dlc = frames.dlc[rows]
        messages = self._headers(CAN_MESSAGE_DTYPE, CAN_MESSAGE, stamps[~error])
        messages["channel"] = self.writer.channel
        messages["flags"] = np.where(flags[~error] & FLAG_REMOTE, REMOTE_FLAG, 0) | np.where(flags[~error] & FLAG_RX, 0, DIR)
        messages["dlc"] = dlc[~error]
        messages["arbitration_id"] = arbitration_id[~error]
        messages["data"] = data[~error]
        if not error.any():
            return messages.tobytes()
        errors = self._headers(CAN_ERROR_DTYPE, CAN_ERROR_EXT, stamps[error])
        errors["channel"] = self.writer.channel
        errors["dlc"] = [len2dlc(int(n)) for n in dlc[error]]
        errors["arbitration_id"] = arbitration_id[error]
        errors["data"] = data[error]
        return _interleave(messages, errors, error)

    @staticmethod
    def _headers(dtype: np.dtype, object_type: int, stamps: np.ndarray) -> np.ndarray:
        objects = np.zeros(len(stamps), dtype=dtype)
        objects["signature"] = b"LOBJ"
        objects["header_size"] = _HEADER_SIZE
        objects["header_version"] = 1
        objects["object_size"] = dtype.itemsize
        objects["object_type"] = object_type
        objects["time_flags"] = TIME_ONE_NANS
        objects["timestamp_ns"] = stamps
        return objects

    def _container(self, chunk: memoryview) -> None:
        """One log container, as BLFWriter._flush writes it."""
        level = self.writer.compression_level
        data = zlib.compress(chunk, level) if level else chunk
        object_size = OBJ_HEADER_BASE_STRUCT.size + LOG_CONTAINER_STRUCT.size + len(data)
        file = self.writer.file
        file.write(OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", OBJ_HEADER_BASE_STRUCT.size, 1, object_size, LOG_CONTAINER))
        file.write(LOG_CONTAINER_STRUCT.pack(ZLIB_DEFLATE if level else NO_COMPRESSION, len(chunk)))
        file.write(data)
        file.write(b"\x00" * (object_size % 4))
        self.writer.uncompressed_size += OBJ_HEADER_BASE_STRUCT.size + LOG_CONTAINER_STRUCT.size + len(chunk)


def _interleave(messages: np.ndarray, errors: np.ndarray, error: np.ndarray) -> bytes:
    """The objects back to back in frame order: row k of a matrix holds object k, the mask keeps its bytes."""
    width = max(messages.itemsize, errors.itemsize)
    rows = np.zeros((len(error), width), dtype=np.uint8)
    rows[~error, : messages.itemsize] = messages.view(np.uint8).reshape(len(messages), messages.itemsize)
    rows[error, : errors.itemsize] = errors.view(np.uint8).reshape(len(errors), errors.itemsize)
    sizes = np.where(error, errors.itemsize, messages.itemsize)
    return rows[np.arange(width) < sizes[:, None]].tobytes()
