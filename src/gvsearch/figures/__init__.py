"""The paper's figures and animations.

Every plot function takes ``ax=`` (a new figure when omitted) and returns a
:class:`PlotResult`: the axes it drew on and its artists by name.
"""

from ._plot import (
    PlotResult,
    agent_colors,
    animate,
    boundary_segments,
    plot_partition,
    plot_phi,
    plot_sensors,
    plot_trajectories,
    plot_uncertainty,
)

__all__ = [
    "PlotResult",
    "agent_colors",
    "animate",
    "boundary_segments",
    "plot_partition",
    "plot_phi",
    "plot_sensors",
    "plot_trajectories",
    "plot_uncertainty",
]
