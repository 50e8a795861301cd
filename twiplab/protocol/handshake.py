"""The handshake of protocols/README.md, section 5: what the host sends and how it judges the answer.

This module is the one source of the host's handshake timing and of its hash-mismatch message (the spec
quotes :data:`HASH_MISMATCH_FORMAT`, generated from it).
"""

from __future__ import annotations

from ._generated import PROTOCOL_HASH, DeviceInfo, Handshake, HostHello

HELLO_INTERVAL_S = 0.25  # resend HostHello this often until a DeviceInfo arrives
HELLO_TIMEOUT_S = 2.0  # then give up: no device

HASH_MISMATCH_FORMAT = (
    "protocol hash mismatch: host 0x{host:08x}, device 0x{device:08x}; refusing to arm "
    "(flash firmware built from the same protocols/twip.toml, or use the twiplab that matches the firmware)"
)


def host_hello() -> HostHello:
    """The HostHello the host sends (carrying this host's PROTOCOL_HASH)."""
    return HostHello(protocol_hash=PROTOCOL_HASH)


def hash_mismatch_message(device_info: DeviceInfo) -> str | None:
    """``None`` if the device runs this protocol; otherwise the text to print before refusing to arm."""
    if device_info.protocol_hash == PROTOCOL_HASH:
        return None
    return HASH_MISMATCH_FORMAT.format(host=PROTOCOL_HASH, device=device_info.protocol_hash)


def device_accepts_arming(device_info: DeviceInfo) -> bool:
    """Whether the device said it will arm: it saw our HostHello and the hashes match."""
    return device_info.handshake == Handshake.MATCH and hash_mismatch_message(device_info) is None
