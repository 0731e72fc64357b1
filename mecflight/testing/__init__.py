"""Test and demonstration tools: link-fault injection."""

from mecflight.testing.faults import FaultProxy, LinkFaults, ProxyStats, parse_link_faults

__all__ = ["FaultProxy", "LinkFaults", "ProxyStats", "parse_link_faults"]
