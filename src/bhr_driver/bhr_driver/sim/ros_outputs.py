"""What a simulation owner publishes: the simulation's clock on ``/clock`` and the ground truth.

Shared by ``ax12_sim`` and ``dynamixel_driver port:=sim`` (whichever process owns the chain owns its
clock). ``/clock`` is absolute on purpose: by ROS convention a domain has one time source, whatever namespace
the robot runs in. Two simulations in one domain must not both publish it (their times differ): the second
runs with ``publish_clock:=false``, and a simulation that sees another ``/clock`` publisher says so once.
``sim/joint_states`` carries the physical joint angles under the physical joint names, so the
simulated camera and the tests see the world as it is, whatever the wiring the driver was told.
"""

from __future__ import annotations

import math

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from bhr_driver.node_utils import steady_timer
from bhr_driver.sim.chain import SimChain, SimClock
from bhr_driver.sim.control_table import TICKS_PER_DEGREE

_RAD_PER_TICK = math.radians(1.0 / TICKS_PER_DEGREE)
#: How often (wall seconds) a clock-publishing simulation looks for another /clock publisher, until it finds one.
CLOCK_CHECK_PERIOD_S = 2.0


class SimOutputs:
    """Publish ``/clock`` (optional) and ``sim/joint_states`` from a chain, at a wall-clock rate.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the chain.
    chain : SimChain
        The simulated servos.
    clock : SimClock
        The chain's clock.
    publish_clock : bool
        Also publish ``/clock``.
    rate_hz : float
        Wall-clock publishing rate (a steady timer, so it runs even when the node uses sim time).
    """

    def __init__(self, node: Node, chain: SimChain, clock: SimClock, publish_clock: bool, rate_hz: float) -> None:
        self.chain = chain
        self.clock = clock
        self._joint_names = [s.joint for s in chain.servos]
        self._clock_pub = None
        if publish_clock:
            # Reliable with depth 1 serves both reliable and best-effort /clock subscribers.
            qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
            self._clock_pub = node.create_publisher(ClockMsg, "/clock", qos)
        self._truth_pub = node.create_publisher(JointState, "sim/joint_states", 10)
        self._node = node
        self._ticks = 0
        self._clock_check_ticks = max(1, round(rate_hz * CLOCK_CHECK_PERIOD_S))
        steady_timer(node, 1.0 / rate_hz, self.publish)

    def _check_single_clock(self) -> None:
        """Warn once if another process also publishes /clock (two time sources: stamps would jump between them)."""
        others = self._node.count_publishers("/clock") - 1
        if others > 0:
            self._node.get_logger().warning(
                f"{others} other publisher(s) of /clock in this ROS domain: two simulations publish their own times. "
                "Run every simulation but one with publish_clock:=false (README, 'Two robots, two machines')"
            )
            self._clock_check_ticks = 0

    def publish(self) -> None:
        """Publish one /clock tick and one ground-truth joint state."""
        self._ticks += 1
        if self._clock_pub is not None and self._clock_check_ticks and self._ticks % self._clock_check_ticks == 0:
            self._check_single_clock()
        stamp_sec, stamp_nsec = divmod(self.clock.now_ns(), 1_000_000_000)
        if self._clock_pub is not None:
            msg = ClockMsg()
            msg.clock.sec, msg.clock.nanosec = stamp_sec, stamp_nsec
            self._clock_pub.publish(msg)
        truth = JointState()
        truth.header.stamp.sec, truth.header.stamp.nanosec = stamp_sec, stamp_nsec
        positions = self.chain.physical_joint_positions()
        truth.name = list(self._joint_names)
        truth.position = [positions[j] for j in self._joint_names]
        truth.velocity = [(-1.0 if s.mirrored else 1.0) * s.velocity * _RAD_PER_TICK for s in self.chain.servos]
        self._truth_pub.publish(truth)
