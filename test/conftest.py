"""Test isolation: every DDS participant stays on loopback, on a domain of its own per run.
Markers: a test marked neither ``ros`` nor ``slow`` is ``unit`` (``./dev test -m unit``)."""
import os
import random

import pytest

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.model.design import Design, load_design

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 101))


@pytest.fixture(scope='session')
def design() -> Design:
    """The design of config/gripper.yaml (immutable: shared by every test)."""
    return load_design()


@pytest.fixture(scope='session')
def path(design) -> CurlPath:
    """Its curl path (lookup tables only)."""
    return CurlPath(design)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if not any(item.get_closest_marker(m) for m in ('ros', 'slow')):
            item.add_marker(pytest.mark.unit)
