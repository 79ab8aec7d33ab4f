"""Streaming frame synchronization: a frame per left image, the nearest right image and
cloud within a tolerance attached. Memory stays bounded by the time window."""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any


@dataclass
class PendingFrame:
    """A left image waiting for its partners."""

    t_ns: int
    left: Any
    best: dict[str, tuple[int, int, Any]] = field(default_factory=dict)  # kind -> (|dt|, dt, item)

    def offer(self, kind: str, t_ns: int, item: Any, tol_ns: int) -> None:
        """Attach item if it is the nearest so far within the tolerance."""
        dt = t_ns - self.t_ns
        if abs(dt) <= tol_ns and (kind not in self.best or abs(dt) < self.best[kind][0]):
            self.best[kind] = (abs(dt), dt, item)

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
            yield frame
