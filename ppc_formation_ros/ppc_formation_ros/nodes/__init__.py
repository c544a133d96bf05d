"""The rclpy nodes: each converts messages to arrays, calls the core, and converts back.

- agent.py, world.py, leader.py       the control loop
- pose_bridge.py                      an agent on the lab's topics (a pose and a cmd_vel per robot)
- recorder.py, markers.py, player.py  recording, drawing and replaying
- foxglove_bridge.py                  the live view
- container.py                        every node of a run in one process
- base.py, params.py, spin.py, tap.py, teleop_input.py, forkserver.py  shared pieces
"""
