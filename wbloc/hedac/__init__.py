"""The paper's method (§III): the HEDAC field, virtual agents on the robot, the whole-body consensus.

Each equation is a plain numpy function named after what it is
(:mod:`~wbloc.hedac.field`, :mod:`~wbloc.hedac.control`); their compiled
twins live beside them in ``wbloc.hedac._fast`` and are selected by
``HeatField(backend="numba")``. Nothing here imports a simulator.

Threads: the compiled kernels use as many numba threads as :func:`set_threads`
last asked for (numba's default until then); results do not depend on it.
"""

from wbloc.hedac._fast.field import kernels_cached
from wbloc.hedac._fast.threads import get_threads, set_threads
from wbloc.hedac.agents import Agents, Body
from wbloc.hedac.baselines import RandomExplorer
from wbloc.hedac.explorer import Explorer
from wbloc.hedac.field import HeatField
from wbloc.hedac.grid import Box, Grid
from wbloc.hedac.policy import ControlGains, Policy, PolicyContext, PolicyFactory, Tick
from wbloc.hedac.smc import SmcExplorer

__all__ = ["Agents", "Body", "Box", "ControlGains", "Explorer", "Grid", "HeatField", "Policy", "PolicyContext",
           "PolicyFactory", "RandomExplorer", "SmcExplorer", "Tick", "get_threads", "kernels_cached",
           "set_threads"]
