"""Per-frame labels from whatever truth a recording has.

Label messages written by ``fsai simulate`` are taken as they are. Otherwise cone
positions in the vehicle frame come from a map and the true pose, a static-test CSV
or EUFS's visible-cones topic; boxes from ``--labels`` are matched to those cones by
projecting each cone's extent into the left image.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fsai_tools.cones import CLASSES, model_for, normalize_class
from fsai_tools.datasets.labels import LabelledImage
from fsai_tools.errors import FsaiError
from fsai_tools.geometry import (
    box_iou,
    invert_T,
    project,
    se2_apply,
    transform_points,
    world_to_vehicle,
)
from fsai_tools.rig import Rig

if TYPE_CHECKING:
    import pandas as pd

MATCH_IOU = 0.3


def _columns_of(rows: Any) -> dict[str, Any]:
    """Label rows (a list of dicts), a table or a column dict, as columns."""
    if isinstance(rows, dict):
        return rows
    if isinstance(rows, list):
        keys = {k for r in rows for k in r}
        return {k: [r.get(k, np.nan) for r in rows] for k in keys}
    return {k: rows[k].to_numpy() for k in rows.columns}


class TruthError(FsaiError):
    """Truth input (static CSV, labels) is unusable."""


def _nearest(points: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance, index) of each query's nearest point: all pairs for a track's few hundred
    cones (scipy's k-d tree costs more to import than to use here), else the k-d tree."""
    if len(points) * len(query) > 4_000_000:
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(points).query(query)
        return np.asarray(dist), np.asarray(idx)
    d2 = ((query[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    idx = d2.argmin(axis=1)
    return np.sqrt(d2[np.arange(len(query)), idx]), idx


class TruthBuilder:
    """Builds label rows for the frames of one ingest."""

    def __init__(self, rig: Rig, max_range_m: float) -> None:
        self.rig = rig
        self.max_range = max_range_m
        self.unmatched = 0

    def from_label_msgs(self, frames: Any, msgs: dict[int, list[Any]]) -> pd.DataFrame:
        """Rows from the simulator's per-frame label messages, keyed by the left stamp."""
        import pandas as pd

        cols = self.label_columns(frames, msgs)
        return pd.DataFrame(cols) if cols is not None else pd.DataFrame()

    def label_columns(self, frames: Any, msgs: dict[int, list[Any]]
                      ) -> dict[str, Any] | None:
        """:meth:`from_label_msgs` as columns (built column by column: a bag holds thousands
        of labels), or None when no label has a frame; ``frames`` has columns t_ns, frame."""
        from fsai_tools.datasets.cdr import label_rows

        t = np.asarray(frames['t_ns'])
        frame_ids = np.asarray(frames['frame'])
        parts: list[np.ndarray] = []
        frame_of: list[int] = []
        for stamp, labels in msgs.items():
            i = int(np.searchsorted(t, stamp))
            cand = [j for j in (i - 1, i) if 0 <= j < len(t) and abs(t[j] - stamp) <= 1_000_000]
            if not cand:
                self.unmatched += 1
                continue
            frame_of += [int(frame_ids[cand[0]])] * len(labels)
            parts.append(label_rows(labels))
        if not frame_of:
            return None
        lab = np.concatenate(parts)
        bl = lab['box_left'].astype(float).reshape(-1, 4)
        br = lab['box_right'].astype(float).reshape(-1, 4)
        kp = lab['keypoints_left'].astype(float).reshape(-1, 14)
        vis = lab['visible_fraction'].astype(np.float32).astype(float)
        cols: dict[str, Any] = {
            'frame': frame_of,
            'cls': [CLASSES[min(int(c), 4)] for c in lab['cone_class']],
            'x1': bl[:, 0], 'y1': bl[:, 1], 'x2': bl[:, 2], 'y2': bl[:, 3],
            'rx1': br[:, 0], 'ry1': br[:, 1], 'rx2': br[:, 2], 'ry2': br[:, 3],
            'pos_x': lab['x'].astype(float), 'pos_y': lab['y'].astype(float),
            'pos_z': lab['z'].astype(float),
            'cone_id': lab['cone_id'].astype(np.int64), 'visible_fraction': vis,
            'knocked_over': lab['knocked_over'] != 0, 'truncated': lab['truncated'] != 0,
            'occluded': 1.0 - vis, 'displaced': lab['displaced'] != 0, 'source': 'bag'}
        for k in range(7):
            cols[f'kp{k}_u'], cols[f'kp{k}_v'] = kp[:, 2 * k], kp[:, 2 * k + 1]
        return cols

    @staticmethod
    def remap_map_ids(rows: Any, frames: Any, cone_map: Any) -> Any:
        """Give map cones the track ids that the labels carry, by position.

        A map from a ConeArrayWithCovariance topic loses the track order; labelled cones
        seen from a known true pose recover it. Map cones no label saw take the ids left
        over, so that a cone's row in map.csv is its track id. ``rows`` (label rows or
        columns), ``frames`` and ``cone_map`` (columns cone_id, cls, x, y) are tables or
        column dicts; the map comes back as it was given, or reordered the same way.
        """
        lab = _columns_of(rows)
        if not lab or 'cone_id' not in lab:
            return cone_map
        ids = np.asarray(lab['cone_id'])
        if len(ids) == 0 or (ids < 0).all():
            return cone_map
        fr = np.asarray(frames['frame'])
        pose = np.full((int(fr.max(initial=-1)) + 1, 3), np.nan)
        pose[fr] = np.column_stack([np.asarray(frames[k], float)
                                    for k in ('true_x', 'true_y', 'true_yaw')])
        lf = np.asarray(lab['frame'])
        known = (lf >= 0) & (lf < len(pose))
        lp = np.full((len(lf), 3), np.nan)
        lp[known] = pose[lf[known]]
        pos = np.column_stack([np.asarray(lab['pos_x'], float), np.asarray(lab['pos_y'], float)])
        keep = ~np.isnan(lp[:, 0]) & ~np.isnan(pos[:, 0])
        if not keep.any():
            return cone_map
        world = se2_apply(lp[keep], pos[keep])
        xy = np.column_stack([np.asarray(cone_map['x'], float), np.asarray(cone_map['y'], float)])
        dist, idx = _nearest(xy, world)
        near = dist < 0.25
        best: dict[int, int] = {}
        for m in np.unique(idx[near]):       # the most frequent id, the smallest on a tie
            vals, counts = np.unique(ids[keep][near][idx[near] == m], return_counts=True)
            best[int(m)] = int(vals[np.argmax(counts)])
        n = len(xy)
        # cones no label saw take the ids no label used, so that row index == track id
        used = set(best.values())
        free = iter(i for i in range(max(n, max(used, default=-1) + 1)) if i not in used)
        new_ids = np.array([best[i] if i in best else next(free) for i in range(n)], np.int64)
        order = np.argsort(new_ids, kind='stable')
        if not np.array_equal(new_ids[order], np.arange(n)):
            return cone_map  # ids out of the map's range: keep the topic's order
        if isinstance(cone_map, dict):
            out = {k: np.asarray(v)[order] for k, v in cone_map.items()}
            out['cone_id'] = new_ids[order]
            return out
        out = cone_map.copy()
        out['cone_id'] = new_ids
        return out.sort_values('cone_id', kind='stable').reset_index(drop=True)

    @staticmethod
    def read_static(path: Path) -> pd.DataFrame:
        """A static-test CSV: class plus x, y (vehicle frame, m) or range_m, bearing_deg."""
        import pandas as pd

        try:
            df = pd.read_csv(path)
        except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
            why = ' '.join(str(err).split())[:100]
            msg = f'{path}: not a CSV ({why})'
            raise TruthError(msg) from None
        df.columns = [c.strip().lower() for c in df.columns]
        cls_col = 'class' if 'class' in df else 'cls' if 'cls' in df else 'tag' if 'tag' in df else None
        if cls_col is None:
            msg = f'{path}: needs a class column and x,y or range_m,bearing_deg'
            raise TruthError(msg)
        cols = ('x', 'y') if {'x', 'y'} <= set(df) else ('range_m', 'bearing_deg') if {
            'range_m', 'bearing_deg'} <= set(df) else None
        if cols is None:
            msg = f'{path}: needs columns x,y or range_m,bearing_deg (got {", ".join(df.columns)})'
            raise TruthError(msg)
        vals = pd.DataFrame({c: pd.to_numeric(df[c], errors='coerce') for c in cols})
        bad = ~np.isfinite(vals.to_numpy(float)).all(axis=1)
        if bad.any():
            row = int(np.nonzero(bad)[0][0]) + 2
            msg = f'{path}: line {row}: {" and ".join(cols)} must be finite numbers'
            raise TruthError(msg)
        if cols == ('x', 'y'):
            x, y = vals['x'], vals['y']
        else:
            r, b = vals['range_m'], np.radians(vals['bearing_deg'])
            x, y = r * np.cos(b), r * np.sin(b)
        try:
            cls = [normalize_class(c) for c in df[cls_col]]
        except ValueError as err:
            raise TruthError(f'{path}: {err}') from None
        return pd.DataFrame({'cone_id': np.arange(len(df)), 'cls': cls, 'x': x, 'y': y})

    def projected_boxes(self, cls: list[str], xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image boxes of cones at vehicle-frame ground points, and whether each is in view."""
        cam = self.rig.left
        n = len(cls)
        boxes = np.full((n, 4), np.nan)
        visible = np.zeros(n, bool)
        if cam is None and n and self.rig.lidar is not None:
            # a LiDAR-only rig: every cone in range of the sensor (it sees all around)
            rng = np.hypot(*(xy - self.rig.lidar.T_base_lidar[:2, 3]).T)
            return boxes, rng <= self.max_range
        if cam is None or n == 0:
            return boxes, visible
        t_cam_base = invert_T(cam.T_base_cam)
        for i in range(n):
            m = model_for(cls[i])
            hw = m.base_width / 2
            corners = np.array([[dx, dy, dz] for dx in (-hw, hw) for dy in (-hw, hw)
                                for dz in (0.0, m.height)]) + [xy[i, 0], xy[i, 1], 0.0]
            uv, z = project(cam.K, transform_points(t_cam_base, corners))
            if np.any(z <= 0.3):
                continue
            box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
            boxes[i] = box
            rng = math.hypot(*(xy[i] - cam.T_base_cam[:2, 3]))
            visible[i] = (box[2] > 0 and box[0] < cam.width and box[3] > 0 and box[1] < cam.height
                          and rng <= self.max_range)
        return boxes, visible

    def from_positions(self, frames: pd.DataFrame, cone_map: pd.DataFrame | None,
                       static: pd.DataFrame | None,
                       truth_cones: list[tuple[int, list[tuple[str, float, float]]]],
                       boxes: list[LabelledImage] | None) -> list[dict[str, Any]]:
        """Rows from known cone positions, with boxes matched to them where labels exist."""
        by_frame: dict[int, LabelledImage] = {}
        if boxes:
            lookup = {int(f): int(f) for f in frames['frame']}
            lookup.update({int(t): int(f) for f, t in zip(frames['frame'], frames['t_ns'])})
            for rec in boxes:
                key = int(rec.stem) if rec.stem.isdigit() else None
                if key is None or key not in lookup:
                    self.unmatched += 1
                    continue
                by_frame[lookup[key]] = rec
        tc_t = np.array([t for t, _ in truth_cones]) if truth_cones else np.array([])
        rows: list[dict[str, Any]] = []
        for _, fr in frames.iterrows():
            frame = int(fr['frame'])
            cand = self._candidates(fr, cone_map, static, truth_cones, tc_t)
            rec = by_frame.get(frame)
            rows += self._frame_rows(frame, cand, rec)
        return rows

    def _candidates(self, fr: pd.Series, cone_map: pd.DataFrame | None,
                    static: pd.DataFrame | None, truth_cones: list[Any], tc_t: np.ndarray
                    ) -> pd.DataFrame | None:
        import pandas as pd

        if cone_map is not None:
            pose = (fr['true_x'], fr['true_y'], fr['true_yaw'])
            if not np.all(np.isfinite(pose)):
                return None
            xy = world_to_vehicle(pose, cone_map[['x', 'y']].to_numpy(float))
            return pd.DataFrame({'cone_id': cone_map['cone_id'], 'cls': cone_map['cls'],
                                 'x': xy[:, 0], 'y': xy[:, 1], 'source': 'map'})
        if static is not None:
            return static.assign(source='static')
        if truth_cones:
            i = int(np.argmin(np.abs(tc_t - fr['t_ns'])))
            if abs(tc_t[i] - fr['t_ns']) > 100_000_000:
                return None
            items = truth_cones[i][1]
            return pd.DataFrame({'cone_id': -1, 'cls': [c for c, _, _ in items],
                                 'x': [x for _, x, _ in items], 'y': [y for _, _, y in items],
                                 'source': 'truth_cones'})
        return None

    def _frame_rows(self, frame: int, cand: pd.DataFrame | None, rec: LabelledImage | None
                    ) -> list[dict[str, Any]]:
        rows = []
        if cand is not None and len(cand):
            proj, vis = self.projected_boxes(list(cand['cls']), cand[['x', 'y']].to_numpy(float))
            cand = cand[vis].reset_index(drop=True)
            proj = proj[vis]
        label_boxes = rec.boxes if rec else []
        matched_label: dict[int, int] = {}
        if cand is not None and len(cand) and label_boxes:
            lb = np.array([[b['x1'], b['y1'], b['x2'], b['y2']] for b in label_boxes])
            iou = box_iou(proj, lb)
            from scipy.optimize import linear_sum_assignment  # (1-2 s of imports)

            ri, ci = linear_sum_assignment(-iou)
            matched_label = {int(c): int(r) for r, c in zip(ri, ci) if iou[r, c] >= MATCH_IOU}
        used = set(matched_label.values())
        for j, b in enumerate(label_boxes):
            row = {'frame': frame, **{k: v for k, v in b.items() if k != 'score'},
                   'source': 'labels'}
            if j in matched_label:
                c = cand.iloc[matched_label[j]]
                row.update({'pos_x': c['x'], 'pos_y': c['y'], 'pos_z': 0.0,
                            'cone_id': int(c['cone_id']), 'source': f'labels+{c["source"]}'})
            rows.append(row)
        if cand is not None:
            for i, c in cand.iterrows():
                if i in used:
                    continue
                rows.append({'frame': frame, 'cls': c['cls'], 'pos_x': c['x'], 'pos_y': c['y'],
                             'pos_z': 0.0, 'cone_id': int(c['cone_id']), 'source': c['source']})
        return rows
