"""Which IPPE candidate a new marker enters the map with. Pure; holds the pending markers' views.

A new marker's candidate must lie flat on the floor (if ``floor``). Without ``floor``, ONE view settles
it when the evidence is clear: the rival reprojects ``single_view_ratio`` times worse, or (structure, a
scoring term, not a rule: markers may be on floors, walls or anywhere) the candidate's normal is within
``structure_agree_deg`` of a co-visible mapped marker's normal, of world up or of horizontal while the
rival's is farther than ``structure_reject_deg`` and reprojection does not contradict it. Otherwise it
must be CONFIRMED by several located views: each view gives both candidates as ``internal_T_marker``;
the right solution stays put while the wrong one moves with the viewpoint, so a candidate enters once it
agrees (``confirm_angle_deg`` and ``confirm_distance_frac`` of the range) with at least
``confirm_views - 1`` earlier views AND at least two more views than the rival does. While both fit
every view (a small viewpoint change moves the wrong one little) the marker waits; only after
``confirm_max_views`` such views does the candidate whose matching reprojection errors sum lower by
``ambiguity_ratio`` win. Candidates within ``confirm_angle_deg`` of each other, or whose rival
reprojects worse than ``max_reprojection_px``, are not ambiguous and enter at once.

Only a candidate that FITS its view enters (``fits``: every corner in front of the camera, reprojection
within ``max_reprojection_px``, the rule mapped markers are held to). A marker seen nearly edge-on has
noisy corners no square explains; IPPE then returns poses that miss them by tens of pixels, even behind
the camera, where the graph's corner factors have no Jacobian (gtsam's cheirality case): the marker's six
degrees of freedom would be free and iSAM2's system indeterminate. Such a marker waits for a better view.

Frames: ``internal`` is the estimator's graph frame; the map holds ``internal_T_marker``.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from slam.config import EstimatorConfig
from slam.projection import tilt_rad
from slam.types import MarkerDetection, PoseCandidate
from tellonav.geometry import Transform
from tellonav.markers import marker_corners


@dataclass(frozen=True, eq=False)
class View:
    """One view of a not yet mapped marker: its IPPE candidates as ``internal_T_marker``, their RMS
    errors (px), the camera-to-marker range (m), the frame it came from and the mapped markers seen with it."""

    poses: tuple[Transform, ...]
    errs: tuple[float, ...]
    range_m: float
    frame_index: int
    detection: MarkerDetection
    covisible: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class NewMarkers:
    """The markers a frame adds (detection and ``internal_T_marker``), and ``(marker_id, reason)`` of
    each it holds back."""

    added: tuple[tuple[MarkerDetection, Transform], ...]
    rejected: tuple[tuple[int, str], ...]


class Confirmation:
    """The pending markers' views, and the decision when one of them enters (see the module)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self._views: dict[int, list[View]] = {}

    @property
    def pending_ids(self) -> tuple[int, ...]:
        """Markers seen but not yet mapped (their IPPE candidate is not confirmed)."""
        return tuple(sorted(self._views))

    def latest_candidates(self) -> dict[int, tuple[Transform, ...]]:
        """Each pending marker's candidates (``internal_T_marker``) in its latest view."""
        return {i: views[-1].poses for i, views in self._views.items() if views}

    def latest_views(self) -> list[View]:
        """Each pending marker's latest view, by marker id."""
        return [self._views[i][-1] for i in sorted(self._views) if self._views[i]]

    def drop(self, marker_id: int) -> None:
        """Forget a marker's views (it entered the map, or re-enters from nothing)."""
        self._views.pop(marker_id, None)

    def new_markers(
        self,
        dets: Sequence[MarkerDetection],
        internal_T_cam: Transform,
        used_ids: Collection[int],
        markers: Mapping[int, Transform],
        in_graph: Collection[int],
        frame_index: int,
        sigma_px: float,
    ) -> NewMarkers:
        """The markers this located frame adds to the graph. ``markers`` is the map (``internal_T_marker``,
        with the anchor and a prior map's markers before they are in the graph): those join once they
        help locate a frame; unknown ones only while mapping (``keep_mapping``)."""
        cfg = self.config
        candidates = [
            d
            for d in dets
            if d.marker_id not in in_graph
            and ((d.marker_id in used_ids) if d.marker_id in markers else cfg.keep_mapping)
        ]
        covisible = [i for i in used_ids if i in markers]
        added: list[tuple[MarkerDetection, Transform]] = []
        rejected: list[tuple[int, str]] = []
        for d in candidates:
            if d.marker_id in markers:  # anchor or prior-map marker: its pose is known
                added.append((d, markers[d.marker_id]))
                continue
            if not any(self.fits(c, d.size_m) for c in d.candidates):
                rejected.append((d.marker_id, "edge_on"))
                continue
            poses = [internal_T_cam * c.cam_T_marker for c in d.candidates]
            chosen: Transform | None = None
            if cfg.floor:
                fit = [self.fits(c, d.size_m) for c in d.candidates]
                tilts = [tilt_rad(p.R[:, 2]) if ok else math.inf for p, ok in zip(poses, fit, strict=True)]
                i = int(np.argmin(tilts))
                if tilts[i] <= math.radians(cfg.floor_tolerance_deg):
                    chosen = poses[i]
                else:
                    rejected.append((d.marker_id, "not_on_floor"))
            else:
                chosen, reason = self._confirm(d, poses, internal_T_cam, covisible, markers, frame_index, sigma_px)
                if reason:
                    rejected.append((d.marker_id, reason))
            if chosen is not None:
                added.append((d, chosen))
                self._views.pop(d.marker_id, None)
        return NewMarkers(tuple(added), tuple(rejected))

    def fits(self, candidate: PoseCandidate, size_m: float) -> bool:
        """Whether a new marker may enter with this IPPE candidate: its corners in front of the camera
        and reprojected within ``max_reprojection_px`` (see the module: an edge-on view's misfit)."""
        if candidate.reprojection_error_px > self.config.max_reprojection_px:
            return False
        return bool(np.all(candidate.cam_T_marker.apply(marker_corners(size_m))[:, 2] > 0))

    def settle(self, view: View, markers: Mapping[int, Transform], sigma_px: float) -> Transform:
        """The candidate of ``view`` to map when no further view will come (a single photo): the one
        structure settles (see ``clear_in_one_view``), else the one with the lower reprojection error."""
        clear = self.clear_in_one_view(view.poses, view.errs, view.covisible, markers, sigma_px)
        return view.poses[int(np.argmin(view.errs)) if clear is None else clear]

    def clear_in_one_view(
        self,
        poses: Sequence[Transform],
        errs: Sequence[float],
        covisible: Sequence[int],
        markers: Mapping[int, Transform],
        sigma_px: float,
    ) -> int | None:
        """The candidate one view settles, or None. Clear by reprojection (the rival fits ``single_view_ratio``
        times worse and above the noise), or by structure (it lies in a known plane / the gravity axes while
        the rival does not) unless reprojection contradicts it; a scoring of evidence, never a rule that
        every marker is on the floor."""
        cfg = self.config
        lo = int(np.argmin(errs))
        if errs[1 - lo] > cfg.single_view_ratio * max(errs[lo], sigma_px / 4):
            return lo
        devs = [self._structure_deviation(p, covisible, markers) for p in poses]
        s = int(np.argmin(devs))
        if (
            devs[s] < math.radians(cfg.structure_agree_deg)
            and devs[1 - s] > math.radians(cfg.structure_reject_deg)
            and errs[s] <= cfg.ambiguity_ratio * max(errs[1 - s], sigma_px / 4)
        ):
            return s
        return None

    @staticmethod
    def _structure_deviation(
        internal_T_marker: Transform, covisible: Sequence[int], markers: Mapping[int, Transform]
    ) -> float:
        """Radians from the candidate's normal to the nearest plausible one: a co-visible mapped marker's
        normal (markers share floors and walls), world up (floor) or horizontal (wall)."""
        n = internal_T_marker.R[:, 2]
        devs = [tilt_rad(n, markers[i].R[:, 2]) for i in covisible]
        tilt = tilt_rad(n)
        devs += [tilt, abs(tilt - math.pi / 2)]
        return min(devs)

    def _confirm(
        self,
        d: MarkerDetection,
        poses: list[Transform],
        internal_T_cam: Transform,
        covisible: list[int],
        markers: Mapping[int, Transform],
        frame_index: int,
        sigma_px: float,
    ) -> tuple[Transform | None, str]:
        """The new marker's ``internal_T_marker`` once a candidate is confirmed across views, else None
        and the reason it waits."""
        cfg = self.config
        errs = [c.reprojection_error_px for c in d.candidates]
        keep = [j for j, c in enumerate(d.candidates) if self.fits(c, d.size_m)]
        poses, errs = [poses[j] for j in keep], [errs[j] for j in keep]
        tol_rad = math.radians(cfg.confirm_angle_deg)
        if len(poses) == 1 or poses[0].angle_to(poses[1]) < tol_rad:
            return poses[0], ""  # no real ambiguity
        clear = self.clear_in_one_view(poses, errs, covisible, markers, sigma_px)
        if clear is not None:
            return poses[clear], ""
        range_m = float(np.linalg.norm(poses[0].t - internal_T_cam.t))
        views = self._views.setdefault(d.marker_id, [])

        def match(pose: Transform, v: View) -> int | None:
            tol_m = max(0.03, cfg.confirm_distance_frac * max(range_m, v.range_m))
            for j, q in enumerate(v.poses):
                if pose.angle_to(q) < tol_rad and float(np.linalg.norm(pose.t - q.t)) < tol_m:
                    return j
            return None

        matches = [[match(pose, v) for v in views] for pose in poses]
        agree = [{k for k, j in enumerate(m) if j is not None} for m in matches]
        best = max(range(2), key=lambda j: (len(agree[j]), -errs[j]))
        rival = 1 - best
        earlier = list(views)
        views.append(View(tuple(poses), tuple(errs), range_m, frame_index, d, tuple(covisible)))
        if len(views) > cfg.confirm_max_views:
            views.pop(0)
        if len(agree[best]) < cfg.confirm_views - 1:
            return None, "waiting_for_views"
        if len(agree[best]) >= len(agree[rival]) + 2:
            return poses[best], ""  # the rival moved with the viewpoint
        if len(views) < cfg.confirm_max_views:
            # both still fit every view: a small viewpoint change moves the wrong one little, wait
            return None, "waiting_for_views"
        # A hovering camera never tells them apart: the summed reprojection errors decide (the wrong
        # solution fits systematically worse).
        sums = [
            errs[c] + sum(v.errs[j] for v, j in zip(earlier, matches[c], strict=True) if j is not None)
            for c in range(2)
        ]
        lo = int(np.argmin(sums))
        if len(agree[lo]) >= cfg.confirm_views - 1 and sums[1 - lo] > cfg.ambiguity_ratio * max(sums[lo], 1e-3):
            return poses[lo], ""
        return None, "ambiguous_flip"
