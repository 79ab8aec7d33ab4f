"""Streaming frame synchronization: a frame per left image, the nearest right image and
cloud within a tolerance attached. Memory stays bounded by the time window.

Each frame also keeps its nearest partner of each kind within :data:`NEAREST_WINDOW_NS`
even beyond the tolerance (``PendingFrame.nearest``), so that a clock offset between the
sensors can be measured (calib-check) and reported (:meth:`FrameSync.tolerance_warnings`)."""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

NEAREST_WINDOW_NS = 150_000_000    # the nearest partner is kept up to 150 ms away
KIND_NAMES = {'right': 'right image', 'cloud': 'LiDAR cloud'}


@dataclass
class PendingFrame:
    """A left image waiting for its partners."""

    t_ns: int
    left: Any
    best: dict[str, tuple[int, int, Any]] = field(default_factory=dict)  # kind -> (|dt|, dt, item)
    nearest: dict[str, tuple[int, int, Any]] = field(default_factory=dict)  # at any offset

    def offer(self, kind: str, t_ns: int, item: Any, tol_ns: int) -> None:
        """Attach item if it is the nearest so far within the tolerance (and keep it as the
        nearest at any offset within :data:`NEAREST_WINDOW_NS`)."""
        dt = t_ns - self.t_ns
        if abs(dt) <= tol_ns and (kind not in self.best or abs(dt) < self.best[kind][0]):
            self.best[kind] = (abs(dt), dt, item)
        if abs(dt) <= NEAREST_WINDOW_NS and (kind not in self.nearest
                                             or abs(dt) < self.nearest[kind][0]):
            self.nearest[kind] = (abs(dt), dt, item)

    def beyond_tolerance(self, kind: str) -> tuple[int, Any] | None:
        """(offset ns, item) of the nearest partner when none is within the tolerance."""
        if kind in self.best or kind not in self.nearest:
            return None
        return self.nearest[kind][1], self.nearest[kind][2]

    def __lt__(self, other: PendingFrame) -> bool:
        return self.t_ns < other.t_ns


class FrameSync:
    """Pairs left images with right images and clouds by header stamp.

    Frames are released in stamp order once the stream has moved ``slack_ns`` past
    them; partners older than that are forgotten.
    """

    def __init__(self, tol_ns: int, slack_ns: int = 1_000_000_000) -> None:
        self.tol_ns = tol_ns
        self.slack_ns = slack_ns
        self.pending: list[PendingFrame] = []
        self.recent: dict[str, deque[tuple[int, Any]]] = {}
        self.duplicates = 0
        self._released_up_to = -1
        self.seen: dict[str, int] = {}                    # partner messages per kind
        self.in_tolerance: dict[str, int] = {}            # released frames with a partner
        self.offsets: dict[str, list[int]] = {}           # nearest offsets (ns) of the others

    def add_left(self, t_ns: int, item: Any) -> None:
        """A left image arrived."""
        if any(f.t_ns == t_ns for f in self.pending) or t_ns <= self._released_up_to:
            self.duplicates += 1
            return
        frame = PendingFrame(t_ns, item)
        for kind, items in self.recent.items():
            for t, it in items:
                frame.offer(kind, t, it, self.tol_ns)
        bisect.insort(self.pending, frame)

    def add(self, kind: str, t_ns: int, item: Any) -> None:
        """A partner (right image, cloud) arrived."""
        self.seen[kind] = self.seen.get(kind, 0) + 1
        for f in self.pending:
            f.offer(kind, t_ns, item, self.tol_ns)
        q = self.recent.setdefault(kind, deque())
        q.append((t_ns, item))
        while q and q[0][0] < t_ns - self.tol_ns - self.slack_ns:
            q.popleft()

    def release(self, now_ns: int | None = None) -> Iterator[PendingFrame]:
        """Frames whose partners can no longer arrive (all of them when now_ns is None)."""
        while self.pending and (now_ns is None
                                or self.pending[0].t_ns < now_ns - self.tol_ns - self.slack_ns):
            frame = self.pending.pop(0)
            self._released_up_to = frame.t_ns
            for kind in self.seen:
                if kind in frame.best:
                    self.in_tolerance[kind] = self.in_tolerance.get(kind, 0) + 1
                elif kind in frame.nearest:
                    self.offsets.setdefault(kind, []).append(frame.nearest[kind][1])
            yield frame

    def tolerance_warnings(self) -> list[str]:
        """A line per partner kind whose messages exist but never fell within the tolerance
        of a left image, with the measured offset (a clock offset between the sensors)."""
        out = []
        tol_ms = self.tol_ns / 1e6
        for kind, n in self.seen.items():
            if not n or self.in_tolerance.get(kind, 0):
                continue
            name = KIND_NAMES.get(kind, kind)
            off = self.offsets.get(kind, [])
            if off:
                med = float(np.median(off)) / 1e6
                need = math.ceil(abs(med) + 10)
                out.append(f'warning: no {name} within --tolerance-ms {tol_ms:g} of any left '
                           f'image although {n} {name} messages exist: the nearest is '
                           f'{med:+.1f} ms from the image (median of {len(off)} frames): a clock '
                           f'offset between the sensors (up to whole periods of the sensor)? '
                           f'Frames keep it as the nearest '
                           f'{name} (fsai calib-check measures the offset); ingest with '
                           f'--tolerance-ms {need} to attach it')
            else:
                out.append(f'warning: no {name} within --tolerance-ms {tol_ms:g} of any left '
                           f'image, nor within {NEAREST_WINDOW_NS / 1e6:g} ms, although {n} '
                           f'{name} messages exist: check the sensors\' clocks')
        return out
