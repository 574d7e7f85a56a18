"""The interchange table: one row per SAMPLE in engineering units (spec/cli.md).

Columns ``t_s,seq,fb1_kgf,fb2_kgf,ax_g,ay_g,az_g,wx_dps,wy_dps,wz_dps,flags``;
``t_s`` is device time from the first sample, unwrapped. This is what the
estimator consumes, whatever the file it came from.
"""

from __future__ import annotations

import numpy as np

TABLE_COLUMNS = (
    "t_s", "seq", "fb1_kgf", "fb2_kgf", "ax_g", "ay_g", "az_g",
    "wx_dps", "wy_dps", "wz_dps", "flags",
)
TABLE_DTYPE = np.dtype(
    [("t_s", "f8"), ("seq", "u2")]
    + [(name, "f8") for name in TABLE_COLUMNS[2:10]]
    + [("flags", "u1")]
)
_SCALE = {  # wire field -> (table column, factor)
    "fb1_gf": ("fb1_kgf", 1e-3), "fb2_gf": ("fb2_kgf", 1e-3),
    "ax_mg": ("ax_g", 1e-3), "ay_mg": ("ay_g", 1e-3), "az_mg": ("az_g", 1e-3),
    "wx_mdps": ("wx_dps", 1e-3), "wy_mdps": ("wy_dps", 1e-3), "wz_mdps": ("wz_dps", 1e-3),
}


def samples_to_table(samples: np.ndarray, t_device_us: np.ndarray) -> np.ndarray:
    """Wire samples to the interchange table.

    Parameters
    ----------
    samples : ndarray, shape (n,), dtype ``SAMPLE_DTYPE``
    t_device_us : ndarray, shape (n,), int64
        Unwrapped device time.

    Returns
    -------
    ndarray, shape (n,), dtype ``TABLE_DTYPE``
    """
    out = np.empty(len(samples), dtype=TABLE_DTYPE)
    t = np.asarray(t_device_us, dtype=np.int64)
    out["t_s"] = (t - t[0]) * 1e-6 if len(t) else 0.0
    out["seq"] = samples["seq"]
    for wire, (col, k) in _SCALE.items():
        out[col] = samples[wire] * k
    out["flags"] = samples["flags"]
    return out


def table_from_columns(**columns: np.ndarray) -> np.ndarray:
    """Build a table from equal-length column arrays (missing ones are zero)."""
    n = len(next(iter(columns.values())))
    out = np.zeros(n, dtype=TABLE_DTYPE)
    for name, values in columns.items():
        if name not in TABLE_DTYPE.names:
            raise KeyError(f"unknown table column {name!r}")
        out[name] = values
    return out
