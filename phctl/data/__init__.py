"""Trajectory data in memory (states, controls, steps, lengths) and the draws of transitions
and windows from it. Reading and writing files is :mod:`phctl.io`'s."""

from ._sampling import sample_transitions as sample_transitions
from ._sampling import sample_windows as sample_windows
from ._sampling import window_transitions as window_transitions
from ._trajectories import Trajectories as Trajectories
from ._trajectories import window_starts as window_starts
