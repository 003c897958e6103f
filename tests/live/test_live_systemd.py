"""The unit lets IP traffic pass only to and from the live view's address: loopback, as configured."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from bighand_capture.live.settings import DEFAULT_HOST
from bighand_capture.service.config import load_config

ROOT = Path(__file__).resolve().parents[2]
# systemd.resource-control(5): "localhost" is 127.0.0.0/8 and ::1/128
SYSTEMD_NAMES = {"localhost": ["127.0.0.0/8", "::1/128"], "any": ["0.0.0.0/0", "::/0"]}


def unit_values(key: str) -> list[str]:
    out: list[str] = []
    for line in (ROOT / "systemd" / "bighand-capture.service").read_text().splitlines():
        if line.startswith(f"{key}="):
            value = line.split("=", 1)[1].split()
            out = [] if not value else out + value  # an empty assignment resets the list (systemd)
    return out


def networks(key: str) -> list[ipaddress.IPv4Network | ipaddress.IPv6Network]:
    return [ipaddress.ip_network(n) for v in unit_values(key) for n in SYSTEMD_NAMES.get(v, [v])]


def test_unit_denies_all_ip_but_the_configured_loopback_live_address() -> None:
    assert unit_values("IPAddressDeny") == ["any"]
    allowed = networks("IPAddressAllow")
    assert allowed and all(n.network_address.is_loopback for n in allowed)  # nothing beyond this host
    hosts = {DEFAULT_HOST, load_config(ROOT / "systemd" / "bighand-capture.toml").live.host}
    for host in hosts:
        addr = ipaddress.ip_address(host)
        assert any(addr in n for n in allowed if n.version == addr.version), host
    assert {"AF_INET", "AF_UNIX", "AF_NETLINK"} <= set(unit_values("RestrictAddressFamilies"))
