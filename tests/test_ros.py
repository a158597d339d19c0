"""ROS 2 nodes on loopback: the same trajectories as in process, and surviving a crash."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("GVSEARCH_REQUIRE_ROS"):
    import rclpy  # noqa: F401  (CI installs the ros extra: missing is a failure there)
else:
    pytest.importorskip("rclpy", reason="the ros extra (pip install '.[ros]') is not installed")

import gvsearch as gv
from gvsearch.decentralized import simulate_decentralized

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "examples" / "paper_case1_hcds.toml"


def _env():
    env = dict(os.environ)
    # Loopback only, and a domain of our own so that concurrent test runs never meet.
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOCALHOST_ONLY"] = "1"
    env["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
    return env


def _node(scenario, i, state_dir, *extra):
    cmd = [sys.executable, "-m", "gvsearch", "ros2", str(scenario), "--robots", str(i)]
    cmd += ["--state-dir", str(state_dir), *extra]
    return subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _wait(procs, timeout=240):
    outs = []
    try:
        for p in procs:
            out, _ = p.communicate(timeout=timeout)
            outs.append(out.decode(errors="replace"))
            assert p.returncode == 0, outs[-1]
    finally:
        # A node that hangs (once, in rclpy's destroy_node under heavy load) must not
        # outlive its test, spinning a core.
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    return outs


def _track(state_dir, i):
    return json.loads((state_dir / f"robot_{i}.json").read_text())


def _instant(state_dir, i):
    f = state_dir / f"robot_{i}.npz"
    if not f.exists():
        return -1
    with np.load(f) as data:
        return json.loads(str(data["meta"]))["t"]


def _one_robot(folder):
    # Case 1's first robot alone, on a coarser grid.
    scenario = folder / "one.toml"
    text = CASE1.read_text().replace("cells = [200, 200]", "cells = [40, 40]")
    first = text.index("[[agents]]")
    rest = text.index("[[agents]]", first + 1)
    strategy = text.index("[strategy]")
    scenario.write_text(text[:rest] + text[strategy:])
    return scenario


def test_case1_one_process_per_robot_equals_the_in_process_run(tmp_path):
    sc = gv.load_scenario(CASE1)
    procs = [_node(CASE1, i, tmp_path, "--max-time", "4", "--timeout", "30") for i in range(4)]
    _wait(procs)
    ref = simulate_decentralized(
        sc.grid(),
        sc.positions(),
        sc.sensors(),
        sc.initial_density(),
        options=sc.options(max_time=4),
    ).result
    for i in range(4):
        tr = _track(tmp_path, i)
        assert tr["times"] == list(range(5))
        np.testing.assert_array_equal(np.array(tr["positions"]), ref.positions[:, i])


def test_a_killed_node_is_absorbed_and_rejoins_from_its_saved_state(tmp_path):
    scenario = tmp_path / "case1.toml"
    text = CASE1.read_text().replace("cells = [200, 200]", "cells = [50, 50]")
    text = 'backend = "numpy"\n' + text.replace("target = 0.05", "target = 0.0")
    scenario.write_text(text)
    n_cells = 50 * 50
    args = ("--max-time", "80", "--timeout", "3", "--period", "0.3")
    state = tmp_path / "state"
    procs = [_node(scenario, i, state, *args) for i in range(4)]
    deadline = time.monotonic() + 120
    while _instant(state, 3) < 3:
        assert time.monotonic() < deadline, "robot 3 never reached instant 3"
        time.sleep(0.05)
    procs[3].send_signal(signal.SIGKILL)
    procs[3].wait()
    killed_at = _instant(state, 3)
    while _instant(state, 0) < killed_at + 12:
        assert time.monotonic() < deadline, "the others stopped after robot 3 died"
        time.sleep(0.05)
    restarted = _node(scenario, 3, state, *args)
    _wait([*procs[:3], restarted])
    tracks = [_track(state, i) for i in range(4)]
    for tr in tracks[:3]:
        assert tr["times"][-1] == 80
    sizes = np.array([tr["cell_sizes"] for tr in tracks[:3]])
    # Instants at which each of the three had dropped robot 3: each drops it on its own
    # timeout, so on a busy machine one may drop it an instant before another.
    without = [
        k
        for k in range(killed_at + 1, len(tracks[0]["neighbors"]))
        if all(3 not in tr["neighbors"][k] for tr in tracks[:3])
    ]
    assert without, "robot 3 was never dropped"
    # Before the crash robot 3 owns cells; once all dropped it, they share all of them.
    assert sizes[:, killed_at - 1].sum() < n_cells
    assert all(sizes[:, k].sum() == n_cells for k in without)
    # It came back: resumed from its file, and counted as a neighbour again.
    mine = tracks[3]
    assert mine["resumed_at"] and mine["resumed_at"][0] > killed_at
    assert mine["times"][-1] == 80
    back = [k for k, nb in enumerate(tracks[0]["neighbors"]) if 3 in nb and k > without[-1]]
    assert back


def test_external_mode_drives_a_vehicle_through_cmd_vel(tmp_path, monkeypatch):
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.executors import SingleThreadedExecutor

    scenario = _one_robot(tmp_path)
    for key, value in _env().items():
        if key.startswith("ROS_"):
            monkeypatch.setenv(key, value)  # the fake vehicle in this process, too
    proc = _node(scenario, 0, tmp_path, "--external", "--max-time", "3")
    rclpy.init()
    try:
        vehicle = rclpy.create_node("fake_vehicle")
        pub = vehicle.create_publisher(PoseStamped, "/robot_0/measured_pose", 10)
        state = {"p": np.array([1.0, 1.0]), "cmds": []}

        def on_cmd(msg):
            # A vehicle that does half of what it is told: the node must use its pose.
            u = np.array([msg.linear.x, msg.linear.y])
            state["cmds"].append(u)
            state["p"] = state["p"] + 0.5 * u

        vehicle.create_subscription(Twist, "/robot_0/cmd_vel", on_cmd, 10)
        ex = SingleThreadedExecutor()
        ex.add_node(vehicle)
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            pose = PoseStamped()
            pose.pose.position.x, pose.pose.position.y = (float(v) for v in state["p"])
            pub.publish(pose)
        vehicle.destroy_node()
    finally:
        rclpy.try_shutdown()
    _wait([proc])
    track = _track(tmp_path, 0)
    assert len(state["cmds"]) == 3
    moved = np.array(track["positions"])
    # Each instant's position is the vehicle's reported pose, not the commanded one.
    expect = np.cumsum([[1.0, 1.0], *(0.5 * u for u in state["cmds"])], axis=0)
    np.testing.assert_allclose(moved, expect, atol=1e-12)


_HANGING_TEARDOWN = """
import re, sys
from pathlib import Path
from gvsearch.ros import _node
from gvsearch.scenarios._scenario import load_scenario

def hang(self):
    # Holds Python's lock for hours, as Fast DDS's teardown once did: no Python
    # thread runs again, only faulthandler's C-level timer.
    re.match(r"(a+)+$", "a" * 64 + "b")

_node.RobotNode.destroy = hang
config = _node.NodeConfig(state_dir=Path(sys.argv[2]), max_time=2, teardown=1.0)
_node.run_robots(load_scenario(Path(sys.argv[1])), [0], config)
"""


def test_a_hanging_teardown_ends_the_process_with_its_tracebacks(tmp_path):
    scenario = _one_robot(tmp_path)
    cmd = [sys.executable, "-c", _HANGING_TEARDOWN, str(scenario), str(tmp_path)]
    done = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr
    assert "Timeout (0:00:01)!" in done.stderr and "in hang" in done.stderr
    # The track was saved before the teardown began.
    assert _track(tmp_path, 0)["times"][-1] == 2
