"""The rclpy side of bags, shared by ``record`` and ``replay``: message classes and QoS.

(tools/bag.py stays free of rclpy so the offline tools read bags without a ROS graph.)
"""
from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos

from logspiral_ros.tools.bag import QosChoice, qos_from_values


def message_class(msgtype: str):
    """'pkg/msg/Type' -> the rclpy message class (raises ImportError/AttributeError)."""
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def bag_qos(profile: QoSProfile) -> Qos:
    """rclpy QoSProfile (as reported by the graph) -> rosbags Qos for the bag metadata."""
    return qos_from_values(
        int(profile.history), profile.depth, int(profile.reliability),
        int(profile.durability), profile.deadline.nanoseconds, profile.lifespan.nanoseconds,
        int(profile.liveliness), profile.liveliness_lease_duration.nanoseconds,
        profile.avoid_ros_namespace_conventions)


def rclpy_qos(choice: QosChoice) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=choice.depth,
        reliability=(ReliabilityPolicy.RELIABLE if choice.reliable
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if choice.transient_local
                    else DurabilityPolicy.VOLATILE))
