"""One robot of a decentralized search as a ROS 2 node.

The node runs an :class:`~gvsearch.decentralized.Agent` and the same protocol as the
in-process simulation, one time instant after another, over topics under
``/robot_<i>/``:

* ``pose`` (``geometry_msgs/PoseStamped``) and ``path`` (``nav_msgs/Path``): where it is
  and where it has been, for viewers and other tools;
* ``state`` (``std_msgs/String``, JSON): its :class:`State` and, for HSDS, its votes;
* ``search`` (``std_msgs/String``, JSON): its search events;
* ``cmd_vel`` (``geometry_msgs/Twist``), with ``external=True`` only: the velocity for
  a real vehicle, whose pose it reads from ``measured_pose`` (``PoseStamped``).

Each phase of an instant ends at a barrier: the node waits until every peer it counts
as alive has sent its message for this instant, re-publishing its own last messages
meanwhile (a late-joining subscriber gets them). A peer silent for ``timeout`` seconds
is dropped: the agent forgets it, so its cell goes to the others. After every instant
the node saves its state; a restarted node loads it and rejoins at the instant its
peers have reached.
"""

from __future__ import annotations

import faulthandler
import json
import math
import sys
import threading
import time as _time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write
from ..decentralized import Agent, SearchEvent, State, Vote
from ..scenarios._scenario import Scenario
from ._codec import decode, encode
from ._env import import_ros

__all__ = ["NodeConfig", "RobotNode", "run_robot"]


@dataclass(frozen=True)
class NodeConfig:
    """How a robot node runs.

    Parameters
    ----------
    state_dir : Path
        Where it saves its state after every instant (``robot_<i>.npz``) and its track
        at the end (``robot_<i>.json``).
    timeout : float, default 3.0
        Seconds of silence after which a peer counts as gone.
    external : bool, default False
        Drive a real vehicle (publish ``cmd_vel``, read ``measured_pose``) instead of
        the simulated first-order one.
    max_time : float, optional
        Override the scenario's ``max_time``.
    resend : float, default 0.2
        Seconds between re-publications while waiting at a barrier.
    period : float, default 0.0
        Wall-clock seconds an instant lasts at least (0: as fast as the peers allow).
    startup : float, default 30.0
        Seconds to wait at the first instant for peers never heard yet (processes
        start at different times).
    teardown : float, optional
        Seconds the nodes' ROS teardown (rclpy's ``destroy_node``, Fast DDS deleting
        its participant) may take once every track is saved. Past them the process
        ends at once with exit status 1, writing every thread's traceback to stderr
        (:func:`faulthandler.dump_traceback_later`: a timer of the caller's own is
        replaced, and cancelled after the teardown): Fast DDS's teardown has been seen
        to spin forever, holding Python's lock, so nothing but that C-level timer can
        end it. None (the default), 0 or infinity wait as long as it takes, and so does
        a process whose stderr has no file descriptor (with a warning); ``gvsearch
        ros2`` sets 60 s.
    """

    state_dir: Path
    timeout: float = 3.0
    external: bool = False
    max_time: float | None = None
    resend: float = 0.2
    period: float = 0.0
    startup: float = 30.0
    teardown: float | None = None


@dataclass
class _Track:
    times: list[int] = field(default_factory=list)
    positions: list[list[float]] = field(default_factory=list)
    neighbors: list[list[int]] = field(default_factory=list)
    cell_sizes: list[int] = field(default_factory=list)
    resumed_at: list[int] = field(default_factory=list)


class RobotNode:
    """Robot ``index`` of ``scenario`` as a ROS 2 node (see the module docstring)."""

    def __init__(self, scenario: Scenario, index: int, config: NodeConfig) -> None:
        ros = import_ros()
        self.ros = ros
        n = len(scenario.agent_list())
        if not 0 <= index < n:
            raise ValueError(f"robot index {index} is not one of the scenario's 0..{n - 1}")
        overrides = {} if config.max_time is None else {"max_time": config.max_time}
        self.options = scenario.options(**overrides)
        self.grid = scenario.grid()
        self.index = index
        self.n_agents = n
        self.config = config
        self.agent = Agent(
            index,
            n,
            _domain(self.grid),
            scenario.positions()[index],
            scenario.sensors()[index],
            np.asarray(scenario.initial_density()),
            self.options,
        )
        self.t = 0
        self.track = _Track()
        self.last_heard: dict[int, float] = {}
        self.latest_time: dict[int, int] = {}
        self.got: dict[tuple[str, int], set[int]] = {}
        self.outbox: dict[int, list[tuple[bool, str]]] = {}
        self.measured: np.ndarray | None = None
        self.state_file = config.state_dir / f"robot_{index}.npz"
        resumed = self.state_file.exists()
        if resumed:
            self._load()
        # Load (or compile) the pass before joining, so that peers never time out on a
        # node busy with its first pass.
        self.agent.compute(self.t, search=False)
        self.node = ros.rclpy.create_node(f"gvsearch_robot_{index}", namespace=f"/robot_{index}")
        qos = ros.QoSProfile(depth=200, reliability=ros.ReliabilityPolicy.RELIABLE)
        self.pub_pose = self.node.create_publisher(ros.PoseStamped, "pose", qos)
        self.pub_path = self.node.create_publisher(ros.Path, "path", qos)
        self.pub_state = self.node.create_publisher(ros.String, "state", qos)
        self.pub_search = self.node.create_publisher(ros.String, "search", qos)
        self.pub_cmd = (
            self.node.create_publisher(ros.Twist, "cmd_vel", qos) if config.external else None
        )
        for j in range(n):
            if j != index:
                for topic in ("state", "search"):
                    self.node.create_subscription(
                        ros.String, f"/robot_{j}/{topic}", self._on_message, qos
                    )
        if config.external:
            self.node.create_subscription(ros.PoseStamped, "measured_pose", self._on_pose, qos)
        self.executor = ros.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.path_msg = ros.Path()
        self.path_msg.header.frame_id = "map"
        if resumed:
            self._catch_up()
        if config.external:
            self._wait_for_vehicle()

    # ------------------------------------------------------------------ messages

    def _on_message(self, msg: Any) -> None:
        try:
            message = decode(msg.data)
        except ValueError:
            return
        j = message.sender
        self.last_heard[j] = _time.monotonic()
        self.latest_time[j] = max(self.latest_time.get(j, -1), message.time)
        self.got.setdefault((_kind(message), message.time), set()).add(j)
        self.agent.hear(message)

    def _on_pose(self, msg: Any) -> None:
        p = msg.pose.position
        self.measured = np.array([p.x, p.y, p.z][: self.grid.ndim])

    def _publish(self, message: State | SearchEvent | Vote) -> None:
        item = (isinstance(message, SearchEvent), encode(message))
        self.outbox.setdefault(message.time, []).append(item)
        self._send(*item)

    def _send(self, search: bool, text: str) -> None:
        out = self.ros.String()
        out.data = text
        (self.pub_search if search else self.pub_state).publish(out)

    def _alive(self) -> list[int]:
        now = _time.monotonic()
        alive = []
        for j in range(self.n_agents):
            if j == self.index:
                continue
            heard = self.last_heard.get(j)
            if heard is not None and now - heard <= self.config.timeout:
                alive.append(j)
            elif j not in self.agent.absent and (heard is not None or self.t > 0):
                self.agent.forget(j)
        return alive

    def _barrier(self, kind: str) -> None:
        """Wait until every live peer sent its ``kind`` message of this instant."""
        start = _time.monotonic()
        last_send = start
        while True:
            self.executor.spin_once(timeout_sec=0.02)
            have = self.got.get((kind, self.t), set())
            alive = self._alive()
            done_peers = {j for j, s in self.agent.known.items() if s.done}
            waiting = [j for j in alive if j not in have and j not in done_peers]
            # At the start nobody is known yet: wait for everyone once, up to the timeout.
            unknown = [
                j for j in range(self.n_agents) if j != self.index and j not in self.last_heard
            ]
            first = self.t == 0 and unknown and _time.monotonic() - start < self.config.startup
            if not waiting and not first:
                return
            now = _time.monotonic()
            if now - last_send >= self.config.resend:
                last_send = now
                for t in (self.t - 1, self.t):
                    for item in self.outbox.get(t, []):
                        self._send(*item)

    # ------------------------------------------------------------------ the loop

    def run(self) -> _Track:
        """Run instants until the agent is done or time is up; returns its track."""
        a = self.agent
        n_max = self.options.n_steps_max
        while True:
            began = _time.monotonic()
            self._instant()
            self._save()
            while _time.monotonic() - began < self.config.period:
                self.executor.spin_once(timeout_sec=0.02)
            if a.done or self.t >= n_max:
                break
            self._move()
            self.t += 1
        self._publish(a.state(self.t))
        self._write_track()
        return self.track

    def _move(self) -> None:
        a = self.agent
        if self.pub_cmd is None:
            a.move()
            return
        u = a.velocity()
        cmd = self.ros.Twist()
        cmd.linear.x, cmd.linear.y = float(u[0]), float(u[1])
        if u.size > 2:
            cmd.linear.z = float(u[2])
        self.pub_cmd.publish(cmd)
        end = _time.monotonic() + self.options.dt
        while _time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
        if self.measured is not None:
            a.position = np.ascontiguousarray(a.domain.project(self.measured[None])[0])
        a.steps_since_search += 1

    def _instant(self) -> None:
        a, t = self.agent, self.t
        self.outbox = {k: v for k, v in self.outbox.items() if k >= t - 1}
        self._publish(a.state(t))
        self._publish_pose()
        self._barrier("state")
        strategy = self.options.strategy
        assert not isinstance(strategy, str)  # SimulationOptions resolves names
        hcds = strategy.searches_on_arrival
        event = None
        if hcds and t > 0 and not a.done:
            event = a.compute(t, search=True)
        elif not a.done:
            a.compute(t, search=False)
            if not hcds:
                self._publish(a.vote(t))
                self._barrier("vote")
                if a.ready_to_search(t):
                    event = a.compute(t, search=True)
        # Every live node says what it searched at every instant (possibly nothing),
        # so the barrier knows when the instant is complete.
        self._publish(event if event is not None else _nothing(a, t))
        self._barrier("search")
        a.check_done()
        self.track.times.append(t)
        self.track.positions.append(a.position.tolist())
        self.track.neighbors.append(list(a.neighbors))
        self.track.cell_sizes.append(0 if a.cell is None else int(a.cell.sum()))

    def _publish_pose(self) -> None:
        ros, a = self.ros, self.agent
        pose = ros.PoseStamped()
        pose.header.frame_id = "map"
        pose.header.stamp = self.node.get_clock().now().to_msg()
        p = a.position
        pose.pose.position.x = float(p[0])
        pose.pose.position.y = float(p[1])
        pose.pose.position.z = float(p[2]) if p.size > 2 else 0.0
        pose.pose.orientation.w = 1.0
        self.pub_pose.publish(pose)
        self.path_msg.header.stamp = pose.header.stamp
        self.path_msg.poses.append(pose)
        self.pub_path.publish(self.path_msg)

    # ------------------------------------------------------------------ state files

    def _save(self) -> None:
        a = self.agent
        meta = {
            "t": self.t,
            "last_search": a.last_search,
            "steps_since_search": a.steps_since_search,
            "done": a.done,
            "track": self.track.__dict__,
        }

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez(
                    fh,
                    position=a.position,
                    centroid=a.centroid,
                    phi=a.phi,
                    meta=np.array(json.dumps(meta)),
                )

        atomic_write(self.state_file, write)

    def _load(self) -> None:
        a = self.agent
        with np.load(self.state_file) as data:
            a.position = np.ascontiguousarray(data["position"])
            a.centroid = np.asarray(data["centroid"]).copy()
            a.phi = np.array(data["phi"], order="C")
            meta = json.loads(str(data["meta"]))
        a.last_search = int(meta["last_search"])
        a.steps_since_search = int(meta["steps_since_search"])
        a.done = bool(meta["done"])
        self.track = _Track(**meta["track"])
        self.t = int(meta["t"]) + 1
        self.track.resumed_at.append(self.t)

    def _wait_for_vehicle(self) -> None:
        """Wait (up to ``startup``) for the vehicle: a cmd_vel subscriber and a first pose.

        A velocity published before the vehicle's subscription is matched is lost, and
        the search starts from where the vehicle really is.
        """
        assert self.pub_cmd is not None
        end = _time.monotonic() + self.config.startup
        while _time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if self.measured is not None and self.pub_cmd.get_subscription_count() > 0:
                break
        if self.measured is not None:
            a = self.agent
            a.position = np.ascontiguousarray(a.domain.project(self.measured[None])[0])

    def _catch_up(self) -> None:
        """After a restart: listen for the peers, then join at the instant they are at."""
        end = _time.monotonic() + self.config.timeout
        while _time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
        if self.latest_time:
            self.t = max(self.t, max(self.latest_time.values()))
        self.track.resumed_at[-1] = self.t

    def _write_track(self) -> None:
        out = self.config.state_dir / f"robot_{self.index}.json"
        from .._io import atomic_text

        atomic_text(out, json.dumps(self.track.__dict__))

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _kind(message: State | SearchEvent | Vote) -> str:
    return message.key[0]


def _nothing(agent: Agent, t: int) -> SearchEvent:
    shape = (0,) * agent.domain.ndim
    return SearchEvent(
        agent.index, t, agent.position.copy(), agent.sensor, shape, shape, np.zeros(shape, bool)
    )


def _domain(grid: Any) -> Any:
    from ..space._domain import as_domain

    return as_domain(grid)


def _arm_teardown_timer(seconds: float | None) -> bool:
    """Start faulthandler's timer for a teardown of ``seconds`` (see NodeConfig.teardown);
    whether it runs. None, 0 or infinity: no limit. Where faulthandler cannot write to
    stderr (no file descriptor: a notebook, click's test runner), a warning instead."""
    if seconds is None or not 0.0 < seconds < math.inf:
        return False
    # What the process printed so far would be lost with it (_exit flushes nothing).
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    try:
        faulthandler.dump_traceback_later(seconds, exit=True)
    except (RuntimeError, ValueError, OSError) as exc:  # io.UnsupportedOperation is OSError
        warnings.warn(
            f"no time limit on the ROS teardown: faulthandler cannot write to stderr ({exc})",
            RuntimeWarning,
            stacklevel=3,
        )
        return False
    return True


def run_robot(scenario: Scenario, index: int, config: NodeConfig) -> _Track:
    """Run robot ``index`` of ``scenario`` as a ROS 2 node until it is done."""
    return run_robots(scenario, [index], config)[index]


def run_robots(scenario: Scenario, robots: list[int], config: NodeConfig) -> dict[int, _Track]:
    """Run one node per robot of ``robots``, each in its own thread, until all are done.

    Returns
    -------
    dict
        Robot index -> its track (times, positions, neighbours, cell sizes).
    """
    ros = import_ros()
    config.state_dir.mkdir(parents=True, exist_ok=True)
    own_context = not ros.rclpy.ok()
    if own_context:
        ros.rclpy.init()
    nodes = [RobotNode(scenario, i, config) for i in robots]
    tracks: dict[int, _Track] = {}
    errors: list[BaseException] = []

    def go(node: RobotNode) -> None:
        try:
            tracks[node.index] = node.run()
        except BaseException as exc:  # re-raised in the caller's thread
            errors.append(exc)

    threads = [threading.Thread(target=go, args=(n,), daemon=True) for n in nodes]
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        if errors:
            # Said now: a teardown that runs out of time ends the process before the
            # error is raised.
            print(f"gvsearch: a robot node failed: {errors[0]!r}", file=sys.stderr)
        timed = _arm_teardown_timer(config.teardown)
        try:
            for n in nodes:
                n.destroy()
            if own_context:
                ros.rclpy.try_shutdown()
        finally:
            if timed:
                faulthandler.cancel_dump_traceback_later()
    if errors:
        raise errors[0]
    return tracks
