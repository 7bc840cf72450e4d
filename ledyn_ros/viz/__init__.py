"""Live plots: the only package that imports rerun (rerun-sdk 0.41, pinned; the ``viz`` extra).

``from ledyn_ros.viz import RerunSink`` loads rerun on first use, so importing this package alone
stays cheap for a node that runs without plots.
"""
from __future__ import annotations

_EXPORTS = ("RerunSink", "RerunSinkError", "parse_target", "connect_url", "make_blueprint", "viewer_env")

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        from . import rerun_sink
        return getattr(rerun_sink, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
