"""The handshake of protocols/README.md, section 5: what the host sends and how it judges the answer."""

from __future__ import annotations

from ._generated import PROTOCOL_HASH, DeviceInfo, Handshake, HostHello

HELLO_INTERVAL_S = 0.25  # resend HostHello this often until a DeviceInfo arrives
HELLO_TIMEOUT_S = 2.0  # then give up: no device


def host_hello() -> HostHello:
    """The HostHello the host sends (carrying this host's PROTOCOL_HASH)."""
    return HostHello(protocol_hash=PROTOCOL_HASH)


def hash_mismatch_message(device_info: DeviceInfo) -> str | None:
    """``None`` if the device runs this protocol; otherwise the text to print before refusing to arm."""
    if device_info.protocol_hash == PROTOCOL_HASH:
        return None
    return (
        f"protocol hash mismatch: host 0x{PROTOCOL_HASH:08X} device 0x{device_info.protocol_hash:08X}; "
        "flash firmware built from the same protocols/twip.toml (refusing to arm)"
    )


def device_accepts_arming(device_info: DeviceInfo) -> bool:
    """Whether the device said it will arm: it saw our HostHello and the hashes match."""
    return device_info.handshake == Handshake.MATCH and hash_mismatch_message(device_info) is None
