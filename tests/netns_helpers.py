"""Private network namespaces for the `netns` tests (the `netns` fixture is in
tests/conftest.py; a test that makes its own namespace calls `require_netns` first)."""

from __future__ import annotations

import os

import pytest
from ehss_drivers.netns import netns_unavailable_reason


def require_netns(what: str = "udp_multicast") -> None:
    """Skip where no private network namespace can be made, naming why; under CI=true
    (CI runs as root) that is a failure."""
    reason = netns_unavailable_reason()
    if reason is None:
        return
    msg = f"no private network namespace for {what}: {reason}"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{msg} (CI=true: the netns tests need root and `ip netns`)")
    pytest.skip(msg)
