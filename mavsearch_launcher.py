"""Console-script entry points for ``mavsearch`` and ``sim-autopilot``.

pymavlink installs a log tool called ``mavsearch.py`` into the same ``bin/``
directory as our scripts, and Python puts a script's own directory first on
``sys.path``, so a plain ``from mavsearch.cli import main`` (or anything that
imports our ``mavsearch`` package, as the emulator does) would import
pymavlink's tool instead.  These launchers, in a module whose name nobody
else uses, drop that directory from the path first.
"""

from __future__ import annotations

import os
import sys


def _unshadow() -> None:
    script_dir = os.path.dirname(os.path.abspath(sys.argv[0]))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != script_dir]
    shadow = sys.modules.get("mavsearch")
    if shadow is not None and not hasattr(shadow, "__path__"):  # a module, not our package
        del sys.modules["mavsearch"]


def mavsearch() -> int:
    _unshadow()
    from mavsearch.cli import main

    return main()


def sim_autopilot() -> int:
    _unshadow()
    from sim_autopilot.cli import main

    return main()


def dask_setup(*_args: object, **_kwargs: object) -> None:
    """``dask scheduler|worker --preload mavsearch_launcher``: the same fix for a Dask
    cluster's processes, whose script (``bin/dask``) sits beside pymavlink's tool too, so
    that the tasks of ``mavsearch sweep --dask`` import our package (docs/sweeps.md)."""
    _unshadow()
