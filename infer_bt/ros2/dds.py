"""DDS as ROS 2 uses it: a participant on a domain, topics named ``rt/<topic>``, ROS 2's default QoS.

Sensor data is best effort and keeps the latest sample (a late frame is worth nothing); commands, the help request
and the tree's status are reliable. `LOOPBACK` is the Cyclone configuration every test and CI run uses: the
loopback interface only, multicast off, the one peer 127.0.0.1; pass your own (``CYCLONEDDS_URI`` or ``config=``)
to reach a robot's network.
"""

from __future__ import annotations

import os

from cyclonedds.core import Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

LOOPBACK = ("<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/></Interfaces>"
            "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
            "<Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>")

SENSOR_QOS = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), Policy.Durability.Volatile)
COMMAND_QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(10),
                  Policy.Durability.Volatile)


_DOMAINS: dict[int, Domain] = {}


def ros_topic(name: str) -> str:
    """The DDS topic of a ROS 2 topic: ``/cmd_vel`` → ``rt/cmd_vel``."""
    return "rt/" + name.lstrip("/")


class Node:
    """One DDS participant with ROS 2's naming and QoS.

    Args:
        domain_id: the ROS_DOMAIN_ID (default: the environment's, else 0).
        config: a Cyclone XML configuration (default: ``CYCLONEDDS_URI`` when set, else `LOOPBACK`).
    """

    def __init__(self, domain_id: int | None = None, config: str | None = None):
        self.domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0")) if domain_id is None else domain_id
        if config is None and not os.environ.get("CYCLONEDDS_URI"):
            config = LOOPBACK
        if config is not None and self.domain_id not in _DOMAINS:  # one configured domain per id and process
            _DOMAINS[self.domain_id] = Domain(self.domain_id, config)
        self.participant = DomainParticipant(self.domain_id)
        self._topics: dict[str, Topic] = {}

    def _topic(self, name: str, msg_type: type) -> Topic:
        if name not in self._topics:
            self._topics[name] = Topic(self.participant, ros_topic(name), msg_type)
        return self._topics[name]

    def publisher(self, name: str, msg_type: type, reliable: bool = True) -> DataWriter:
        return DataWriter(self.participant, self._topic(name, msg_type), COMMAND_QOS if reliable else SENSOR_QOS)

    def subscription(self, name: str, msg_type: type, reliable: bool = False, depth: int = 1) -> DataReader:
        qos = COMMAND_QOS if reliable else Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(depth))
        return DataReader(self.participant, self._topic(name, msg_type), qos)
