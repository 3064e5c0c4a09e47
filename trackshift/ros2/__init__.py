"""The ROS 2 bridge: a trackshift run on an rmw_zenoh network, and a ROS 2 robot in a run.

``trackshift ros2-bridge`` (`trackshift.ros2.node`) is a process beside the services. It
publishes a run's camera frames, steps, sub-task events and commands as ROS 2 topics, and with
``--robot`` it stands in for the simulator: a ROS 2 robot's camera images become the training
env's frames and the learner's commands its velocity commands. docs/ROS2.md says how to run it
against ROS 2 Jazzy and what was tested.

- `types`: the message types, their CDR (rosbags) and RIHS01 type hashes;
- `graph`: rmw_zenoh's key expressions, liveliness tokens, QoS chunk and attachment;
- `convert`: trackshift messages to ROS 2 messages and back;
- `robot`: the robot stand-in's lockstep loop, transport-free;
- `node`: the Zenoh I/O and the command line.
"""
