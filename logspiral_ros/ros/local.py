"""Nodes of one process that find each other: the in-process fast path.

A driver node registers itself under its namespace; a controller built later in the same
process (``bringup``, the launch file's ``gripper`` process) attaches to it and runs its
update in the driver's CAN receive thread: read -> update -> write in one thread, without a
DDS hop (ros2_control's controller_manager pattern). Nodes in other processes use topics.
"""
from __future__ import annotations

import threading
from typing import Any

_lock = threading.Lock()
_drivers: dict[tuple[int, str], Any] = {}


def register_driver(context: Any, namespace: str, driver: Any) -> None:
    with _lock:
        _drivers[id(context), namespace] = driver


def unregister_driver(context: Any, namespace: str, driver: Any) -> None:
    with _lock:
        if _drivers.get((id(context), namespace)) is driver:
            del _drivers[id(context), namespace]


def local_driver(context: Any, namespace: str) -> Any | None:
    """The driver node of this process in rclpy ``context`` and ``namespace``, if any."""
    with _lock:
        return _drivers.get((id(context), namespace))
