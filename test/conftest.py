"""Test isolation: every DDS participant stays on loopback, on a domain of its own per run.
Markers: a test marked neither ``ros`` nor ``slow`` is ``unit`` (``./dev test -m unit``)."""
import os
import random

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 101))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if not any(item.get_closest_marker(m) for m in ('ros', 'slow')):
            item.add_marker(pytest.mark.unit)
