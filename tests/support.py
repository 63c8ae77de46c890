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
