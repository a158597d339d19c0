"""Steps per second of gvsearch.envs.SearchEnv (run by hand, not by CI).

    python benchmarks/envs_throughput.py [--steps N] [--threads 1 2]

5 agents, a 100 x 100 grid, 11 x 11 crops (the sizes of the issue). For each thread
count of the numba pass it prints, in steps per second (median of 5 repeats):

* ``pass``: the fused partition-and-search pass alone, the floor under everything;
* ``Simulation.step``: the library's step with given velocities (the pass plus
  moving, records and POS bookkeeping), what the environment drives;
* ``env, random actions``: a plain random-action loop of the ParallelEnv (actions
  sampled from its spaces, observations built), the floor of the PettingZoo API;
* ``env, HCDS expert``: the environment driven by the HCDS expert policy.

Episodes last 200 steps (truncated; the POS target is set out of reach, as in a
training run that has not yet learned to finish) and the loops reset the environment
when one ends; resets are counted in. Besides wall-clock rates it prints rates by this
process's CPU time, which on a shared, busy machine estimate what an idle core gives
(with one numba thread, CPU time is the work done; waiting for a core is left out).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numba
import numpy as np

from gvsearch.core._partition import evaluate
from gvsearch.envs import SearchEnv, policies
from gvsearch.scenarios import from_dict
from gvsearch.strategies import Simulation

SCENARIO = {
    "domain": {"lower": [0.0, 0.0], "upper": [10.0, 10.0], "cells": [100, 100]},
    "density": {"kind": "random_mixture", "components": 3, "seed": 1},
    "agents": {"count": 5, "seed": 2, "k": [0.5, 0.9], "alpha": [0.05, 0.5]},
    "strategy": {"name": "hcds", "max_time": 1e6},
    "control": {"law": "saturated", "gain": 0.5, "max_speed": 0.3},
}


def rate(step: Callable[[], None], n: int, repeats: int = 5) -> tuple[float, float]:
    """Steps per second by wall clock and by CPU time (medians of ``repeats``)."""
    for _ in range(20):
        step()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        for _ in range(n):
            step()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return n / statistics.median(wall), n / statistics.median(cpu)


def measure(env: SearchEnv, steps: int) -> dict[str, tuple[float, float]]:
    """The four rates of the module docstring, on one environment."""
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    sim = env.simulation
    assert sim is not None  # the pass and Simulation.step run on this episode's team
    rates = {
        "pass": rate(
            lambda: evaluate(
                sim.domain,
                sim.pos,
                sim.team,
                sim.phi,
                search=True,
                backend="numba",
                workspace=sim.workspace,
            ),
            steps,
        )
    }
    # A Simulation of its own: the environment's stops at max_steps.
    free = Simulation(
        sim.domain,
        sim.positions,
        sim.team.sensors,
        sim.phi,
        options=sim.options.replace(max_time=1e7),
    )
    u = np.full_like(sim.positions, 0.01)
    rates["Simulation.step"] = rate(lambda: free.step(velocities=u), steps)
    space = env.action_space(env.possible_agents[0])
    low, high = space.low, space.high  # type: ignore[attr-defined]

    def random_step() -> None:
        if not env.agents:
            env.reset()
        env.step({a: rng.uniform(low, high) for a in env.possible_agents})

    env.reset(seed=0)
    rates["env, random actions"] = rate(random_step, steps)
    expert = policies.HCDS()
    obs: dict = {}

    def expert_step() -> None:
        nonlocal obs
        if not env.agents:
            obs = env.reset()[0]
            expert.reset(env)
        obs = env.step(expert(env, obs))[0]

    env.reset(seed=0)
    rates["env, HCDS expert"] = rate(expert_step, steps)
    return rates


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    env = SearchEnv(from_dict(SCENARIO), crop_size=11, max_steps=200, pos_target=0.9999)
    for threads in args.threads:
        numba.set_num_threads(threads)
        for name, (w, c) in measure(env, args.steps).items():
            print(
                f"threads={threads}  {name:22s} wall {w:7.0f} steps/s ({1e6 / w:7.1f} us)"
                f"   cpu {c:7.0f} steps/s ({1e6 / c:7.1f} us)"
            )


if __name__ == "__main__":
    main()
