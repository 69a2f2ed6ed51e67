"""Launch the virtual rig (node /rig) and, optionally, its analysis node (/rig_analysis).

    ros2 launch hill_rig_ros rig.launch.py
    ros2 launch hill_rig_ros rig.launch.py analysis:=true analysis_input:=samples
    ros2 launch hill_rig_ros rig.launch.py joint_states:=true   # encoder on /joint_states
    ros2 launch hill_rig_ros rig.launch.py params_file:=/path/to/my_rig.yaml

Parameters come from ``config/rig_node.yaml`` of the installed share directory unless
``params_file`` names another file (same format: ``/rig: ros__parameters: ...``). With
``joint_states:=true`` the rig's ~/encoder (sensor_msgs/JointState, joint "load",
position in m) is remapped to /joint_states, and the analysis node reads it there.
Interface and timing: docs/ros-interface.md. Needs launch_ros (a ROS 2 install; there
is no PyPI wheel of it).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "hill_rig_ros"
ENCODER = "/rig/encoder"


def generate_launch_description() -> LaunchDescription:
    params_file = LaunchConfiguration("params_file")
    analysis = LaunchConfiguration("analysis")
    joint_states = LaunchConfiguration("joint_states")

    def remapped(condition: str) -> IfCondition:
        return IfCondition(PythonExpression(["'", joint_states, "'.lower() ", condition,
                                             " ('true', '1')"]))

    def rig(condition: str, remappings: list) -> Node:
        return Node(package=PACKAGE, executable="rig_node", name="rig", output="screen",
                    parameters=[params_file], remappings=remappings,
                    condition=remapped(condition))

    def analysis_node(condition: str, remappings: list) -> Node:
        return Node(package=PACKAGE, executable="analysis_node", name="rig_analysis",
                    output="screen", remappings=remappings,
                    parameters=[{"input": LaunchConfiguration("analysis_input")}],
                    condition=IfCondition(PythonExpression(
                        ["'", analysis, "'.lower() in ('true', '1') and '", joint_states,
                         "'.lower() ", condition, " ('true', '1')"])))

    to_joint_states = [(ENCODER, "/joint_states")]
    return LaunchDescription([
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), "config",
                                                "rig_node.yaml"]),
            description="ROS 2 parameter file of the rig node"),
        DeclareLaunchArgument("analysis", default_value="false",
                              description="also run the analysis node (true/false)"),
        DeclareLaunchArgument("analysis_input", default_value="encoder",
                              description="analysis node input: encoder or samples"),
        DeclareLaunchArgument("joint_states", default_value="false",
                              description="publish the encoder as /joint_states (true/false)"),
        rig("not in", []),
        rig("in", to_joint_states),
        analysis_node("not in", []),
        analysis_node("in", to_joint_states),
    ])
