"""Helpers shared by the live-input and replay tests (not a test module)."""

import struct
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"


def packb(value: object) -> bytes:
    """The MessagePack encoding of ``value`` (None, bool, int, float, str, list, dict): the wire
    format of the messages a Meshcat page sends to its server. Enough for test messages."""
    if value is None:
        return b"\xc0"
    if value is True or value is False:
        return b"\xc3" if value else b"\xc2"
    if isinstance(value, int):
        return bytes([value]) if 0 <= value < 128 else b"\xd3" + struct.pack(">q", value)
    if isinstance(value, float):
        return b"\xcb" + struct.pack(">d", value)
    if isinstance(value, str):
        data = value.encode()
        if len(data) < 32:
            return bytes([0xA0 | len(data)]) + data
        return b"\xda" + struct.pack(">H", len(data)) + data
    if isinstance(value, list | tuple):
        head = (
            bytes([0x90 | len(value)])
            if len(value) < 16
            else b"\xdc" + struct.pack(">H", len(value))
        )
        return head + b"".join(packb(v) for v in value)
    if isinstance(value, dict):
        head = (
            bytes([0x80 | len(value)])
            if len(value) < 16
            else b"\xde" + struct.pack(">H", len(value))
        )
        return head + b"".join(packb(k) + packb(v) for k, v in value.items())
    raise TypeError(f"cannot pack {type(value).__name__}")


def packed_floats(packed: bytes, key: str) -> list[float]:
    """The array of doubles stored under ``key`` in a packed Meshcat message (MessagePack)."""
    i = packed.index(bytes([0xA0 | len(key)]) + key.encode()) + 1 + len(key)
    if packed[i] == 0xDC:
        n, i = struct.unpack(">H", packed[i + 1 : i + 3])[0], i + 3
    else:
        n, i = packed[i] & 0x0F, i + 1
    values = []
    for _ in range(n):
        assert packed[i] == 0xCB, "expected float64 elements"
        values.append(struct.unpack(">d", packed[i + 1 : i + 9])[0])
        i += 9
    return values


def position_in_scene(meshcat, path: str) -> list[float]:
    """Translation of ``path`` as the Meshcat scene has it (4×4 column-major "matrix")."""
    return packed_floats(meshcat._GetPackedTransform(path), "matrix")[12:15]


def cursor_in_scene(meshcat) -> list[float]:
    """Where the MAPLES overlay's operator cursor is in the Meshcat scene."""
    return position_in_scene(meshcat, "/maples/cursor")
