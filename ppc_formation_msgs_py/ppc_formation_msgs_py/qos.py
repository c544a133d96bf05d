"""Named QoS profiles, defined once.

- CONTROL: measurements, commands and feed-forward. Reliable and volatile, with a queue deep
  enough that a lockstep run never drops a sample (a subscription with many publishers on one
  topic needs depth >= n).
- STATE: /world/poses and the agents' edge views, the same reliability.
- CLOCK: /clock is published reliably. It is compatible with rclpy's own best-effort clock
  subscription, and a recorder that asks for reliable delivery gets every tick.
- CLOCK_LISTENER: a node's own /clock reader (nodes/run_clock.py), best effort as rclpy's is:
  a reliable reader of a process that died would hold the world's last acknowledgements.
- DIAGNOSTICS: reliable, depth 100.
- MARKERS: /formation/markers, reliable, depth 10 (a viewer wants the latest picture; the
  recorder's KEEP_ALL subscription still gets every message).
- TELEOP: the leader's /formation/cmd_vel subscription. Best effort, depth 10, so that it
  matches any publisher: teleop_twist_keyboard's reliable one as well as a best-effort joystick.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

CONTROL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
STATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)
CLOCK_LISTENER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
MARKERS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
TELEOP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                    durability=DurabilityPolicy.VOLATILE)
