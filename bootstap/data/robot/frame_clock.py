"""Which clock times a camera stream's frames (docs/mcap.md §3): the capture stamp (header.stamp / foxglove
timestamp) when it is *sane*, else publish_time when it differs from log_time and is sane, else log_time.
`clock_is_sane` defines "sane"."""

from __future__ import annotations

import numpy as np


def clock_is_sane(t_ns: np.ndarray, log_ns: np.ndarray) -> bool:
    """A per-message clock is usable for frame spacing when, in canonical order:

    1. no value is zero;
    2. at least 90 % of the values are distinct (duplicates are dropped later);
    3. its median spacing is within a factor of 10 of log_time's median spacing;
    4. no step differs from the matching log_time step by more than max(1 s, 10 median log steps)
       (no jumps to another clock). A constant offset (a replayed bag with old stamps) is fine.
    """
    n = len(t_ns)
    if n == 0 or np.any(t_ns <= 0):
        return False
    if n == 1:
        return True
    t, lg = t_ns.astype(np.float64), log_ns.astype(np.float64)
    if len(np.unique(t_ns)) < 0.9 * n:
        return False
    dt = np.diff(np.sort(t))
    dl = np.diff(np.sort(lg))
    md = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
    ml = float(np.median(dl[dl > 0])) if np.any(dl > 0) else 0.0
    if md <= 0:
        return False
    if ml > 0 and not 0.1 <= md / ml <= 10.0:
        return False
    tol = max(1e9, 10.0 * ml)
    return bool(np.all(np.abs(np.diff(t) - np.diff(lg)) <= tol))


def choose_clock(stamp_ns: np.ndarray, publish_ns: np.ndarray, log_ns: np.ndarray) -> tuple[np.ndarray, str]:
    """(times in ns, 'stamp' | 'publish_time' | 'log_time') for one stream, in canonical order."""
    if clock_is_sane(stamp_ns, log_ns):
        return stamp_ns, "stamp"
    if np.any(publish_ns != log_ns) and clock_is_sane(publish_ns, log_ns):
        return publish_ns, "publish_time"
    return log_ns, "log_time"
