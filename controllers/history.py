"""Stacked observation histories: one rule for the training wrapper
(``needle_gym.rl.vec_env.VecObservationHistory``), its single-env twin and the policy adapter.

``history=h`` frames, ``stride=s`` control periods apart, oldest first, ending at the current period:

* ``reduce="last"``: frame j is the observation of period t - (h - 1 - j) s (a window of (h - 1) s + 1 periods);
* ``reduce="mean"``: frame j is the mean of the s observations of periods t - (h - j) s + 1 .. t - (h - 1 - j) s
  (a window of h s periods): the same span in h frames with the measurement noise averaged over each stride
  instead of skipped (decimation with a box filter; for raw measurements, the noise sd of a frame drops by
  sqrt(s));
* ``reduce="geometric"``: consecutive means over blocks that double towards the past: the newest frame is the
  mean of the last s periods, the one before of the 2 s periods before those, ..., the oldest of s 2^(h-1)
  periods (a window of s (2^h - 1) periods: h = 8, s = 10 spans 127.5 s in 8 frames), for a long memory in few
  inputs.

Means are taken in float64 and stored as float32.

The buffer holds one observation per period of the window, oldest first; a new episode fills it with its first
observation, so every frame starts equal to it (the periods that follow enter as they are played).
"""

from __future__ import annotations

import numpy as np

__all__ = ["HISTORY_REDUCE", "MAX_WINDOW", "HistoryBuffer", "history_window", "stack_history", "check_history_reduce"]

HISTORY_REDUCE = ("last", "mean", "geometric")


def check_history_reduce(reduce: str) -> str:
    if reduce not in HISTORY_REDUCE:
        raise ValueError(f"history_reduce must be one of {HISTORY_REDUCE}, got history_reduce={reduce!r}")
    return reduce


#: Longest buffer (control periods) a history may need: 50 episodes of the paper's 2000 periods.
MAX_WINDOW = 100_000


def history_window(history: int, stride: int, reduce: str = "last") -> int:
    """Periods the buffer holds for ``history`` frames ``stride`` periods apart (at most :data:`MAX_WINDOW`)."""
    reduce = check_history_reduce(reduce)
    if reduce == "geometric":
        w = stride * (2**history - 1)
    else:
        w = history * stride if reduce == "mean" else (history - 1) * stride + 1
    if w > MAX_WINDOW:
        raise ValueError(f"history={history}, history_stride={stride}, history_reduce={reduce!r} needs a window of "
                         f"{w} control periods; at most {MAX_WINDOW} are allowed")
    return w


def _block_starts(history: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, spans)`` of the geometric blocks in the buffer (oldest first): first period and length."""
    spans = stride * 2 ** np.arange(history - 1, -1, -1)
    return np.concatenate([[0], np.cumsum(spans)[:-1]]), spans


def stack_history(buf: np.ndarray, history: int, stride: int, reduce: str = "last") -> np.ndarray:
    """``(B, history * d)`` float32 frames (oldest first) from the buffer ``buf`` ``(B, window, d)``."""
    b, w, d = buf.shape
    if w != history_window(history, stride, reduce):
        raise ValueError(f"buffer of {w} periods; history={history}, stride={stride}, reduce={reduce!r} needs "
                         f"{history_window(history, stride, reduce)}")
    if reduce == "geometric":
        starts, spans = _block_starts(history, stride)
        sums = np.add.reduceat(buf.astype(np.float64), starts, axis=1)
        return (sums / spans[None, :, None]).astype(np.float32).reshape(b, history * d)
    if reduce == "mean" and stride > 1:
        frames = buf.reshape(b, history, stride, d).mean(axis=2, dtype=np.float64)
        return frames.astype(np.float32).reshape(b, history * d)
    return np.array(buf[:, ::stride], dtype=np.float32).reshape(b, history * d)  # a copy, never a view


class HistoryBuffer:
    """The last ``window`` observations of ``batch`` series, ``(batch, window, d)`` float32, as a ring: a new
    period overwrites the oldest slot (no shifting of the whole window every period); :meth:`stack` lays the
    window out oldest first only when frames are needed (once per decision)."""

    def __init__(self, batch: int, window: int, d: int):
        self.buf = np.zeros((batch, window, d), dtype=np.float32)
        self.pos = 0  # slot of the oldest period

    def fill(self, rows, obs: np.ndarray) -> None:
        """Every slot of ``rows`` holds ``obs[rows]`` (an episode start)."""
        self.buf[rows] = obs[rows, None, :]

    def push(self, obs: np.ndarray) -> None:
        """Append one period ``obs`` ``(batch, d)`` for every series."""
        self.buf[:, self.pos] = obs
        self.pos = (self.pos + 1) % self.buf.shape[1]

    def ordered(self, rows=None) -> np.ndarray:
        """The window oldest first, ``(rows, window, d)``."""
        b = self.buf if rows is None else self.buf[rows]
        return b if self.pos == 0 else np.concatenate((b[:, self.pos:], b[:, : self.pos]), axis=1)

    def stack(self, history: int, stride: int, reduce: str = "last", rows=None) -> np.ndarray:
        """:func:`stack_history` of the window (``rows`` only, if given)."""
        return stack_history(self.ordered(rows), history, stride, reduce)
