"""The steady-state rule, shared by the run (which ends a driven run once it has been steady
long enough) and the analysis (which measures only the steady state): one definition, below
both, so that the engine imports no analysis.

The steady state starts at ``v t = factor <F>_late / kappa`` (``late_mean_onset``), with
``<F>_late`` the mean traction over the later half of the samples; an avalanche of the
recording grid is a maximal run of consecutive decreases of ``F`` (``runs_of_decrease``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["late_mean_onset", "runs_of_decrease", "steady_progress", "steady_state_start"]


def late_mean_onset(F: np.ndarray, kappa: float, factor: float = 2.0) -> float:
    """``factor <F>_late / kappa``, with ``<F>_late`` the mean of ``F`` (n,) over its later half:
    the rule for the start of the steady state in units of ``v t`` (the runner applies it online
    to end a run steady long enough)."""
    return factor * float(np.mean(F[len(F) // 2:])) / kappa


def steady_state_start(vt: np.ndarray, F: np.ndarray, kappa: float,
                       steady_from: float | None = None, factor: float = 2.0) -> tuple[float, str]:
    """Start of the steady state in units of ``v t`` and how it was chosen.

    ``vt``, ``F``: shape (n,). Returns ``(vt_start, rule)``.
    """
    if steady_from is not None:
        return float(steady_from), "given"
    start = late_mean_onset(F, kappa, factor)
    if len(vt) and start > vt[0] + 0.8 * (vt[-1] - vt[0]):
        return float(vt[0] + 0.8 * (vt[-1] - vt[0])), "fallback: last fifth of the run"
    return start, f"{factor} <F>_late / kappa"


def runs_of_decrease(Fs: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Start indices i (the sample before the first decrease) and end indices j (the last
    decreasing sample) of the maximal runs of ``Fs[k+1] < Fs[k] - threshold`` in ``Fs`` (n,)."""
    dec = Fs[1:] < Fs[:-1] - threshold
    if not dec.any():
        return np.zeros(0, int), np.zeros(0, int)
    d = np.diff(np.concatenate([[0], dec.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)        # index k of first True in dec -> sample k is "before"
    ends = np.flatnonzero(d == -1)          # one past last True in dec -> last decreasing sample
    return starts, ends


def steady_progress(vt: np.ndarray, F: np.ndarray, kappa: float) -> dict:
    """Where a driven run stands on its way to a steady state long enough.

    ``vt``, ``F``: the samples of the driving so far, shape (n,). The onset is
    ``late_mean_onset``, ``2 <F>_late / kappa``: while the tissue still loads elastically
    (F ~ kappa v t) it lies beyond the last sample (1.5 v t), so it cannot be passed before the
    loading curve has bent over. Returns ``onset_vt``, ``steady_vt`` (v t since the onset,
    >= 0) and ``avalanches``: the maximal runs of consecutive decreases of F on the recording
    grid that start after the onset (the avalanches of MODEL.md at delta_t = the recording
    interval, found as ``analysis.Avalanches`` finds them).
    """
    vt, F = np.asarray(vt, np.float64), np.asarray(F, np.float64)
    if len(F) < 4:
        return {"onset_vt": float("inf"), "steady_vt": 0.0, "avalanches": 0}
    onset = late_mean_onset(F, kappa)
    starts, _ = runs_of_decrease(F[vt >= onset], 0.0)
    return {"onset_vt": onset, "steady_vt": max(0.0, float(vt[-1] - onset)), "avalanches": len(starts)}
