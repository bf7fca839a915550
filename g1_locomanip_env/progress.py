"""A progress bar of a simulated run on stderr: simulated seconds against the run's limit, and what it is doing.

    bar = SimProgress(90.0, desc="capstone", enabled=True)
    ...
    bar.update(sim.time, expert.phase.name)   # cheap: call it every few ticks
    bar.close(sim.time, "DONE")

stderr, so a script whose stdout is its result (``--json -`` style, or a table) stays clean; ``enabled`` None shows
it only when stderr is a terminal (tqdm's rule). Drawing is throttled by tqdm (at most ~10 redraws a second), so
the bar costs a control loop next to nothing.
"""

from __future__ import annotations

import math
import sys

__all__ = ["SimProgress"]


class SimProgress:
    """A tqdm bar of simulated time, 0 to ``total_s`` (the run's limit: a run that ends early stops short of it),
    with a status text (a phase name)."""

    def __init__(self, total_s: float, *, desc: str = "sim", enabled: bool | None = None) -> None:
        from tqdm import tqdm

        if not (math.isfinite(total_s) and total_s > 0):
            raise ValueError(f"total_s must be finite and > 0, got {total_s!r}")
        self._bar = tqdm(total=round(float(total_s), 3), desc=desc, unit="sim s", file=sys.stderr,
                         disable=None if enabled is None else not enabled, dynamic_ncols=True,
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} sim s "
                                    "[{elapsed}<{remaining}, {rate_noinv_fmt}]{postfix}")  # rate: x real time
        self._status: str | None = None

    def update(self, t_s: float, status: str | None = None) -> None:
        """The run is at simulated time ``t_s`` (s), doing ``status``."""
        bar = self._bar
        if status is not None and status != self._status:
            self._status = status
            bar.set_postfix_str(status, refresh=False)
        t = min(round(float(t_s), 3), bar.total)
        if t > bar.n:
            bar.update(t - bar.n)

    def close(self, t_s: float | None = None, status: str | None = None) -> None:
        """The run is over (at ``t_s``, ``status``): draw the bar a last time and release the line."""
        if t_s is not None:
            self.update(t_s, status)
        self._bar.refresh()
        self._bar.close()
