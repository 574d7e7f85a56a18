"""The recording sinks a command asks for with ``--mcap FILE`` and ``--rerun MODE``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..dispatch import Listener
from ..errors import UsageError


def make_recording_sinks(mcap_path: str | Path | None, rerun_mode: str | None,
                         metadata: dict[str, Any] | None = None) -> list[Listener]:
    """Build the MCAP and Rerun sinks of a run (``monitor``, ``static``, ``simulate``).

    Parameters
    ----------
    mcap_path : str or Path or None
        The ``.mcap`` file to write, or None.
    rerun_mode : str or None
        A ``--rerun`` mode (``spawn``, ``connect[=URL]``, ``serve``,
        ``save=FILE.rrd``), or None.
    metadata : dict, optional
        Run parameters for the MCAP metadata record (keys containing "key"
        are dropped). ``{"link": "ant"}`` marks a raw topic of ANT bytes.

    Returns
    -------
    list of Listener
        Not yet opened: each opens in ``on_start`` (or its first data).

    Raises
    ------
    UsageError
        A bad ``--rerun`` mode or an ``--mcap`` path without ``.mcap`` (exit 2),
        before anything is opened.
    """
    sinks: list[Listener] = []
    if mcap_path is not None:
        path = Path(mcap_path)
        if path.suffix.lower() != ".mcap":
            raise UsageError(f"--mcap {path}: the file name must end in .mcap")
        if path.is_dir():
            raise UsageError(f"--mcap {path}: is a directory")
        from .mcap import McapSink

        sinks.append(McapSink(path, metadata))
    if rerun_mode is not None:
        from .rerun import RerunSink

        sinks.append(RerunSink(rerun_mode))
    return sinks
