"""Old path of :mod:`sitl_bridge.fleet.sweep.toml`, kept only for ``sitl.py`` and ``sitl_netns.py``.

Those two are being edited by another change this session; when it is merged their imports move to
``sitl_bridge.fleet.sweep.toml`` and this file is deleted (tests/unit/test_imports.py lists it).
"""

from sitl_bridge.fleet.sweep.toml import dumps

__all__ = ["dumps"]
