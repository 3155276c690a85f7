"""Several people before one mirror: one :class:`~.fitter.MirrorFitter` per tracked
person/reflection pair, one camera and one mirror plane shared by all of them.

Each track keeps its own body, beta and warm start. The mirror's normal is the scene's,
and every track's fit is pulled towards that one normal (the fitter's stream-plane term,
``seq_plane``), so more people give a better mirror, not several disagreeing ones:

* with a ``normal_prior`` (the calibration's: the vanishing point of every pair's
  correspondences together), that is the scene's normal. Each fit's own normal wanders
  more than it: on the crowd bench a track's fitted normal is 0.1-0.4 deg off while the
  vanishing point of 3 people is 0.04 deg off (docs/benchmarks.md), and its errors (the
  body model's, the track's pose) do not average out over frames;
* without one, the tracks' running normals are averaged, weighted by their precision
  (frames fitted over the spread of their per-frame normals).

The offset is shared too, up to one scale for the scene. One camera cannot see metric
scale: a track's scene (body, distance, mirror) can be scaled about the camera centre
without changing an image point, and each track starts at its own stature estimate (the
shape prior's, from the body's proportions). But every track sees the same mirror, so
once two tracks have fitted ``scale_after`` frames, each one's scene is rescaled
(:meth:`~.shape.ShapePolicy.match_scale`) so that its mirror offset is the median (in log)
of all of theirs: the people's statures relative to each other are then what the mirror
says, and the scene's one scale is the median of their stature estimates. (Without it a
track fitted 12% too big stood 0.5-1.3 m too far, behind another person.)

A track unseen for longer than ``reset_gap_s`` restarts cold when it comes back (keeping
its beta and the scene's normal); one unseen for longer than ``forget_s`` is forgotten.

Shapes: an observation holds real (25, 3) and mirror (25, 3) BODY_25 pixels and
confidence, as for one pair.
"""

import math
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional

import numpy as np
import torch

from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting.batch import fit_frames
from mirror_pose_ros.types import FitResult, Observation


@dataclass
class Track:
    """One tracked pair: its fitter, when it was last seen and how many frames it fitted."""

    fitter: object
    last_seen: float
    frames: int = 0
    normal_sum: Optional[np.ndarray] = None  # its per-frame fitted normals, summed
    scatter: float = 0.0  # summed squared distance of each to the running mean

    def observe_normal(self, n):
        """One frame's fitted normal (3,): the track's spread of them is its precision."""
        if n is None:
            return
        n = np.asarray(n, dtype=np.float64)
        if self.normal_sum is not None:
            mean = self.normal_sum / np.linalg.norm(self.normal_sum)
            n = n if n @ mean >= 0 else -n
            self.scatter += float(np.sum((n - mean) ** 2))
            self.normal_sum = self.normal_sum + n
        else:
            self.normal_sum = n.copy()

    def weight(self):
        """How much its running normal counts: frames over the spread of its per-frame
        normals (their variance), the spread floored at (0.1 deg)^2 so a new track with two
        agreeing frames does not outweigh all."""
        var = self.scatter / max(self.frames - 1, 1)
        return self.frames / max(var, np.deg2rad(0.1) ** 2)


def median_offset(offsets) -> float:
    """The scene's one mirror offset from the pairs' (metres, each at its own stature's
    scale): their median in log, so that a pair's scale error counts the same either way.
    Live (:meth:`SceneFitter._share_scale`) and offline (:func:`scene_statures`)."""
    return float(np.exp(fast.median(np.log(list(offsets)))))


class SceneFitter:
    """Fit every pair of a frame with a shared mirror plane.

    Args:
        make_fitter: () -> a new MirrorFitter (camera, normal prior, config of the scene).
        reset_gap_s: a track unseen this long restarts cold (beta kept).
        forget_s: a track unseen this long is forgotten.
        normal_prior: (3,) the calibration's mirror normal (camera frame) or None.
    """

    def __init__(self, make_fitter: Callable[[], object], reset_gap_s: float = 1.0,
                 forget_s: float = 5.0, normal_prior: Optional[np.ndarray] = None,
                 share_scale: bool = True, scale_after: int = 10,
                 scale_tolerance: float = 0.02):
        self.make_fitter = make_fitter
        self.reset_gap_s, self.forget_s = reset_gap_s, forget_s
        # the mirror offset shared (up to the scene's scale): after scale_after frames of
        # two tracks or more, a track off the median offset by more than scale_tolerance
        # (relative) is rescaled to it (False: each track keeps its own scale, e.g. a
        # stature given for every track)
        self.share_scale, self.scale_after = share_scale, scale_after
        self.scale_tolerance = scale_tolerance
        self.tracks: Dict[int, Track] = {}
        self.normal: Optional[np.ndarray] = None  # (3,) the mirror's, shared
        self.errors: Dict[int, ValueError] = {}  # the last frame's, of the pairs not fitted
        self.normal_prior = normal_prior

    @property
    def normal_prior(self) -> Optional[np.ndarray]:
        """The calibration's normal (3,) or None; when set, the scene's normal."""
        return self._normal_prior

    @normal_prior.setter
    def normal_prior(self, value):
        self._normal_prior = None if value is None else \
            np.asarray(value, dtype=np.float64) / np.linalg.norm(value)

    def fit(self, pairs: Dict[int, Observation], stamp: float,
            own: Optional[dict] = None) -> Dict[int, FitResult]:
        """Fit this frame's pairs {track id: Observation}, their solves together
        (:func:`~.batch.fit_frames`). Returns {track id: FitResult}; a pair that cannot
        be fitted (too few keypoints) is left out, its warm start reset and its error in
        ``errors``. ``own``: {track id: (fitter, Observation)} of tracks the caller's
        fitters are to fit here, with the others (a live stream's primary track: its
        result is returned too, as is); they share the normal."""
        for tid in [t for t, tr in self.tracks.items() if stamp - tr.last_seen > self.forget_s]:
            del self.tracks[tid]
        results, self.errors = {}, {}
        jobs = []
        for tid, (fitter, obs) in sorted((own or {}).items()):
            self._caller_track(tid, fitter, stamp)
            jobs.append((tid, fitter, obs))
        for tid in sorted(pairs):
            jobs.append((tid, self._pair_track(tid, stamp).fitter, pairs[tid]))
        outcomes = fit_frames([(f, obs, f.previous_state) for _, f, obs in jobs])
        for (tid, f, _), res in zip(jobs, outcomes):
            if isinstance(res, ValueError):
                f.previous_state = None
                self.errors[tid] = res
                continue
            results[tid] = res
            self.tracks[tid].frames += 1
            self.tracks[tid].observe_normal(res.plane_normal)
        self._share_plane()
        if self.share_scale:
            self._share_scale()
        for track in self.tracks.values():  # every track's next fit pulled to the normal
            f = track.fitter
            if self.normal is not None and f.seq_plane is not None:
                plane = f.seq_plane.clone()
                plane[:3] = torch.as_tensor(self.normal, dtype=plane.dtype)
                f.seq_plane = plane
        for tid, res in results.items():
            if own and tid in own:
                continue  # (the caller's track: its result as its fitter gave it)
            if self.normal is not None:
                plane = self.tracks[tid].fitter.seq_plane
                res.extras['stream_plane'] = (self.normal.copy(), float(plane[3]))
            res.extras['track'] = tid
        return results

    def _pair_track(self, tid, stamp):
        """A pair's track, new (its own fitter) or known (cold again after a gap), seen
        now."""
        track = self.tracks.get(tid)
        if track is None:
            fitter = self.make_fitter()
            checks = fitter.config.get('scene_restart_checks')
            if checks is not None:  # (a scene's tracks are checked from frame 1: config)
                fitter.restart_checks = tuple(int(n) for n in checks)
            track = self.tracks[tid] = Track(fitter, stamp)
        elif stamp - track.last_seen > self.reset_gap_s:
            track.fitter.previous_state = None  # back after a while: cold, same beta
        track.last_seen = stamp
        return track

    def _caller_track(self, tid, fitter, stamp):
        """The track of a caller's fitter (a new one where the fitter is new), seen now."""
        track = self.tracks.get(tid)
        if track is None or track.fitter is not fitter:
            track = self.tracks[tid] = Track(fitter, stamp)
        track.last_seen = stamp
        return track

    def _share_plane(self):
        """The scene's normal: the calibration's, else the tracks' running normals averaged
        by their precision (:meth:`Track.weight`)."""
        if self._normal_prior is not None:
            self.normal = self._normal_prior.copy()
            return
        normals, weights = [], []
        for track in self.tracks.values():
            p = track.fitter.seq_plane
            if p is None or not track.frames:
                continue
            n = p[:3].detach().double().numpy()
            normals.append(n / max(np.linalg.norm(n), 1e-12))
            # precision-weighted: a track whose fitted normal wanders (a small far
            # reflection, an awkward pose) says less about the mirror
            weights.append(track.weight())
        if not normals:
            return
        normals = np.array(normals)
        ref = normals[int(np.argmax(weights))]
        normals[normals @ ref < 0] *= -1.0  # one orientation
        mean = (np.array(weights)[:, None] * normals).sum(0)
        self.normal = mean / np.linalg.norm(mean)

    def _share_scale(self):
        """Rescale each track whose mirror offset is off the tracks' median (in log) by
        more than ``scale_tolerance``, once two tracks have ``scale_after`` frames (only
        tracks seen within ``reset_gap_s`` count). A track more than 1.5x off is left
        alone: a plane that far off is another failure (a wrong pairing), not a stature."""
        offsets = {}
        latest = max((tr.last_seen for tr in self.tracks.values()), default=0.0)
        for tid, track in self.tracks.items():
            p = track.fitter.seq_plane
            if p is None or track.frames < self.scale_after or \
                    latest - track.last_seen > self.reset_gap_s:
                continue
            d = abs(float(p[3]))
            if d > 1e-6:
                offsets[tid] = d
        if len(offsets) < 2:
            return
        ref = median_offset(offsets.values())
        for tid, d in offsets.items():
            ratio = ref / d
            if abs(math.log(ratio)) > math.log(1.5):
                continue
            if abs(ratio - 1.0) > self.scale_tolerance:
                self.tracks[tid].fitter.match_scale(ratio)

    def tracked(self) -> List[int]:
        """Ids of the tracks with a fitter, in order."""
        return sorted(self.tracks)


def scene_statures(make_fitter, pairs, frames=15):
    """Each pair's stature (m) at the scene's one scale: {pair: [Observation]} -> {pair:
    stature}. One camera sees the ratio of a pair's stature to the mirror's offset, not
    their size: a shape pass over each pair's first ``frames`` frames (a fresh fitter from
    ``make_fitter()`` each) gives both at one scale, and each pair is scaled so that its
    mirror lies at the pairs' median offset (in log). The people's sizes relative to each
    other are then the mirror's; the scene's scale is the median of their stature guesses.
    A pair whose pass fits no frame is left out. The live scene does the same as it goes
    (:class:`SceneFitter`); ``mirror-pose fit`` on several people calls this."""
    found = {}
    for k, obs in pairs.items():
        probe = make_fitter()
        try:
            probe.estimate_shape(obs[:frames])
        except ValueError:
            continue
        scale = probe.shape_pass_scale()
        if scale is not None and scale[1] > 1e-6:
            found[k] = scale
    if len(found) < 2:
        return {}
    ref = median_offset(d for _, d in found.values())
    return {k: h * ref / d for k, (h, d) in found.items()}
