"""wbloc: whole-body ergodic exploration (HEDAC) and contact-based object localization.

Start from :mod:`wbloc.scenario` (``load``), :mod:`wbloc.trial` (``make_explorer``)
and :mod:`wbloc.rigs`; the method itself is in :mod:`wbloc.field` and
:mod:`wbloc.control`, orchestrated by :class:`wbloc.explorer.Explorer`.
"""

__version__ = "0.1.0"
