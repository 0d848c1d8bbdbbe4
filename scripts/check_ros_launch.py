"""Where ROS 2 is installed: parse a YAML launch file with ROS's own launch_yaml / launch_ros frontend, evaluate
its arguments, conditions and namespaces as ``ros2 launch`` would (no process is started) and print each node's
fully qualified name and parameter files, to compare with what ``selfsup-motion launch`` reads.

    python scripts/check_ros_launch.py launch/online.launch.yaml [NAME:=VALUE ...]
"""
import sys
import launch_ros  # noqa: F401  (registers node, push-ros-namespace)
from launch_yaml import Parser
from launch import LaunchContext
from launch.actions import DeclareLaunchArgument, GroupAction
from launch_ros.actions import Node

root, parser = Parser.load(sys.argv[1])
ld = parser.parse_description(root)
ctx = LaunchContext()
for a in sys.argv[2:]:
    k, v = a.split(":=")
    ctx.launch_configurations[k] = v


def visit(entities, depth=0):
    for e in entities:
        if isinstance(e, DeclareLaunchArgument):
            if e.name not in ctx.launch_configurations:
                ctx.launch_configurations[e.name] = "".join(s.perform(ctx) for s in e.default_value)
            print("  " * depth, "arg", e.name, "=", ctx.launch_configurations[e.name])
            continue
        cond = getattr(e, "condition", None)
        if cond is not None and not cond.evaluate(ctx):
            print("  " * depth, type(e).__name__, "(condition false)")
            continue
        if isinstance(e, Node):
            e._perform_substitutions(ctx)
            print("  " * depth, "node", e.node_name, "params:", e._Node__expanded_parameter_arguments,
                  "remaps:", e.expanded_remapping_rules)
            continue
        print("  " * depth, type(e).__name__)
        if isinstance(e, GroupAction):
            visit(e.get_sub_entities(), depth + 1)
        else:
            visit(e.execute(ctx) or [], depth + 1)


visit(ld.entities)
