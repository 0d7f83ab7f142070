"""Start the ARL stack on a full ROS 2 install: ``ros2 launch arl_planner arl_stack.launch.py``.

Pip installs have no ``ros2 launch``; ``arl stack`` starts the same nodes with the same
parameter files.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from arl_planner.ros.node_main import DISCOVERY_RANGE, SAFE_DISCOVERY
from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """The recorder (``record:=false`` leaves it out), bridge, planner and adapter nodes with
    msg_configs/params/*.yaml, in the ROS namespace ``namespace:=car1`` (empty: the root).

    In a namespace every name of the stack is under it (its /clock and /tf too: see
    docs/architecture.md, "Stacks side by side"); the parameter files' ``/**/<node>`` keys
    apply there, and each node remaps its time source to ``clock`` in its namespace itself
    (``arl_planner.ros.node_main.CLOCK_REMAP``). Several stacks side by side: one launch per
    namespace on the same domain."""
    params = os.path.join(get_package_share_directory("arl_planner"), "msg_configs", "params")
    scenario = LaunchConfiguration("scenario")
    policy = LaunchConfiguration("policy")
    mode = LaunchConfiguration("mode")
    record = LaunchConfiguration("record")
    namespace = LaunchConfiguration("namespace")
    # Lockstep starts once the planner (and the recorder, when recording) has subscribed; the
    # planner subscribes once the bridge (and the recorder) listen to its commands.
    # (IfCondition's truth values: true / 1, any case)
    subscribers = PythonExpression(["2 if '", record, "'.lower() in ('true', '1') else 1"])
    # Discovery stays on this machine unless the user set its range.
    local = [] if os.environ.get(DISCOVERY_RANGE) else [
        SetEnvironmentVariable(DISCOVERY_RANGE, SAFE_DISCOVERY)]
    return LaunchDescription([
        *local,
        DeclareLaunchArgument("scenario", default_value="s1", description="scenario name or path"),
        DeclareLaunchArgument("policy", default_value="default", description="checkpoint dir"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep|realtime"),
        DeclareLaunchArgument("record", default_value="true", choices=["true", "false"],
                              description="record the run to bags/<run>/ (MCAP)"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="ROS namespace of the stack (car1); empty: root"),
        Node(package="arl_planner", executable="recorder_node", name="arl_recorder",
             namespace=namespace,
             parameters=[os.path.join(params, "arl_recorder.yaml")], output="screen",
             condition=IfCondition(record)),
        Node(package="arl_planner", executable="sim_bridge_node", name="sim_bridge",
             namespace=namespace,
             parameters=[os.path.join(params, "sim_bridge.yaml"),
                         {"scenario": scenario, "mode": mode,
                          "min_frame_subscribers": subscribers,
                          "min_outcome_subscribers": subscribers,  # the adapter (+ recorder)
                          "min_step_subscribers": subscribers}], output="screen"),
        Node(package="arl_planner", executable="planner_node", name="arl_planner",
             namespace=namespace,
             parameters=[os.path.join(params, "arl_planner.yaml"),
                         {"policy": policy, "min_cmd_subscribers": subscribers}],
             output="screen"),
        Node(package="arl_planner", executable="adapter_node", name="arl_adapter",
             namespace=namespace,
             parameters=[os.path.join(params, "arl_adapter.yaml"), {"policy": policy}],
             output="screen"),
    ])
