"""The ROS nodes' teardown timer (NodeConfig.teardown), with stand-ins for ROS and the
nodes: it runs without the ros extra."""

import io
import math
import sys
import types

import pytest

from gvsearch.ros import _node


@pytest.fixture
def stand_ins(monkeypatch):
    """ROS and RobotNode stand-ins; what was torn down, in order."""
    done = []

    class Node:
        def __init__(self, scenario, index, config):
            self.index = index

        def run(self):
            if self.index == 9:
                raise KeyError("robot 9 failed")
            return f"track {self.index}"

        def destroy(self):
            done.append(self.index)

    rclpy = types.SimpleNamespace(
        ok=lambda: False, init=lambda: None, try_shutdown=lambda: done.append("shutdown")
    )
    monkeypatch.setattr(_node, "import_ros", lambda: types.SimpleNamespace(rclpy=rclpy))
    monkeypatch.setattr(_node, "RobotNode", Node)
    timers = []
    monkeypatch.setattr(
        _node.faulthandler,
        "dump_traceback_later",
        lambda seconds, exit: timers.append(("armed", seconds, exit)),
    )
    monkeypatch.setattr(
        _node.faulthandler, "cancel_dump_traceback_later", lambda: timers.append("cancelled")
    )
    return done, timers


@pytest.mark.parametrize("limit", [None, 0.0, math.inf, 5.0])
def test_every_node_is_torn_down_whatever_the_limit(stand_ins, tmp_path, limit):
    done, timers = stand_ins
    config = _node.NodeConfig(state_dir=tmp_path, teardown=limit)
    tracks = _node.run_robots(None, [0, 1], config)  # type: ignore[arg-type]
    assert tracks == {0: "track 0", 1: "track 1"}
    assert done == [0, 1, "shutdown"]
    # Only a finite, positive limit arms the timer, and the teardown's end cancels it.
    assert timers == ([("armed", 5.0, True), "cancelled"] if limit == 5.0 else [])


def test_a_stderr_without_a_descriptor_tears_down_without_a_timer(tmp_path, monkeypatch):
    done = []
    node = types.SimpleNamespace(run=lambda: "t", destroy=lambda: done.append(0), index=0)
    rclpy = types.SimpleNamespace(ok=lambda: True, init=None, try_shutdown=None)
    monkeypatch.setattr(_node, "import_ros", lambda: types.SimpleNamespace(rclpy=rclpy))
    monkeypatch.setattr(_node, "RobotNode", lambda *args: node)
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # faulthandler needs a descriptor
    config = _node.NodeConfig(state_dir=tmp_path, teardown=5.0)
    with pytest.warns(RuntimeWarning, match="no time limit on the ROS teardown"):
        assert _node.run_robots(None, [0], config) == {0: "t"}  # type: ignore[arg-type]
    assert done == [0]


def test_a_failed_node_is_said_before_the_teardown_and_raised_after(stand_ins, tmp_path, capsys):
    done, timers = stand_ins
    config = _node.NodeConfig(state_dir=tmp_path, teardown=5.0)
    with pytest.raises(KeyError, match="robot 9 failed"):
        _node.run_robots(None, [0, 9], config)  # type: ignore[arg-type]
    assert "a robot node failed: KeyError('robot 9 failed')" in capsys.readouterr().err
    assert done == [0, 9, "shutdown"] and timers == [("armed", 5.0, True), "cancelled"]
