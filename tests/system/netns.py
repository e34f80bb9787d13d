"""The system tests' namespaces are the library's (rig.netns): one implementation for tests and `rig test`."""

from rig.netns import UDP_CAN_SETTINGS, UDP_CHANNEL, NetNs, NetnsUnavailable, network_namespace, unavailable_reason

__all__ = ["UDP_CAN_SETTINGS", "UDP_CHANNEL", "NetNs", "NetnsUnavailable", "network_namespace", "unavailable_reason"]
