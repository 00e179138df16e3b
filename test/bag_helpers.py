"""Test-side bag makers: a counter bag written with the project's BagWriter, damaged copies."""
from __future__ import annotations

import shutil
from pathlib import Path

from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

COUNTER_TOPIC = '/x'


def counter_value(i: int) -> float:
    """Distinct bytes per message (never 0.0), so a payload can be found in the file."""
    return i + 0.5


def counter_time_ns(i: int) -> int:
    return 10**9 + i * 10**6


def counter_bag(path: Path, storage: str = 'mcap', n: int = 2000,
                per_flush: int = 100) -> list[bytes]:
    """Float64 ``counter_value(i)`` on /x at ``counter_time_ns(i)``, flushed every
    per_flush messages (one MCAP chunk each), closed cleanly; returns the payloads."""
    from logspiral_ros.tools.bag import BagWriter
    payloads = [serialize_message(Float64(data=counter_value(i))) for i in range(n)]
    with BagWriter(path, storage) as writer:
        conn = writer.add_topic(COUNTER_TOPIC, 'std_msgs/msg/Float64')
        for i, data in enumerate(payloads):
            writer.write(conn, counter_time_ns(i), data)
            if (i + 1) % per_flush == 0:
                writer.flush()
    return payloads


def storage_path(bag: Path) -> Path:
    return next(p for p in sorted(bag.iterdir()) if p.suffix in ('.mcap', '.db3'))


def damaged_copy(bag: Path, dest: Path, data: bytes) -> Path:
    """A copy of bag (metadata.yaml as closed) whose storage file holds ``data``."""
    shutil.rmtree(dest, ignore_errors=True)
    shutil.copytree(bag, dest)
    storage_path(dest).write_bytes(data)
    return dest
