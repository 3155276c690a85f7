"""Keeping the track, mixed into :class:`~mirror_pose_ros.fitting.fitter.MirrorFitter`:
detector left/right swaps undone before fitting, and a lost track (a cost spike, or a fit
far from this frame's mirror triangulation) refitted from scratch."""

import time

import numpy as np
import torch

from mirror_pose_ros.body.keypoints import BODY25
from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting import init as finit
from mirror_pose_ros.fitting.formulations import FLIP25, unit
from mirror_pose_ros.fitting.state import person_scale
from mirror_pose_ros.geometry.camera import project
from mirror_pose_ros.geometry.mirror import reflect_points
from mirror_pose_ros.geometry.vanishing import epipolar_distance
from mirror_pose_ros.types import Observation

FLIP25_PAIRS = [(i, j) for i, j in enumerate(FLIP25) if i < j]
LIMB25 = [BODY25.index(f'{side}_{j}') for side in ('right', 'left')
          for j in ('elbow', 'wrist', 'knee', 'ankle')]
PAIR_A = np.array([i for i, _ in FLIP25_PAIRS])
PAIR_B = np.array([j for _, j in FLIP25_PAIRS])
# the four pairings of a left/right pair's keypoints with its projections, stacked
_SWAP_OBS = np.concatenate([PAIR_A, PAIR_B, PAIR_B, PAIR_A])
_SWAP_PROJ = np.concatenate([PAIR_A, PAIR_B, PAIR_A, PAIR_B])
_AS_IS_AND_FLIPPED = np.stack([np.arange(25), FLIP25])  # a view's labels, and flipped


class Tracking:
    """Swap correction and re-initialization (state: ``_recent_costs``,
    ``_last_reinit_check``)."""

    def _correct_swaps(self, obs, previous, pred=None):
        """Undo a detector's left/right swaps before fitting. Returns (observation, count).
        ``pred``: the previous fit's projections (:meth:`_predict_2d`), if made already.

        Warm start: a left/right pair whose swapped labels land much nearer the previous
        fit's projection is swapped back, unless the two views as labelled agree on the
        mirror's epipolar lines and swapped do not (then the previous fit is what is
        wrong: ``_views_agree_as_labelled``). Cold start (two views): a pair that is off the
        mirror's epipolar lines as labelled but on them when swapped is swapped in one of
        the views, and we cannot tell which: it is dropped from both.
        """
        if not self.form.needs_mirror and previous is None:
            return obs, 0
        real, mirror = obs.real.copy(), None if obs.mirror is None else obs.mirror.copy()
        count = 0
        if previous is not None:
            pred_real, pred_mirror = self._predict_2d(previous) if pred is None else pred
            views = [(real, pred_real)]
            if mirror is not None and pred_mirror is not None:
                views.append((mirror, pred_mirror))
            a, b = PAIR_A, PAIR_B
            swaps = []
            for kp, proj in views:
                margin = 60.0 * person_scale(kp)  # px: 60 per 1000 px of body height
                seen = (kp[a, 2] > 0) & (kp[b, 2] > 0)
                # |a - proj a|, |b - proj b|, |b - proj a|, |a - proj b| of every pair
                diff = kp[_SWAP_OBS, :2] - proj[_SWAP_PROJ]                    # (4P, 2)
                dist = np.sqrt((diff * diff).sum(1)).reshape(4, -1)
                as_is, swapped = dist[0] + dist[1], dist[2] + dist[3]
                swaps.append(seen & (swapped + margin < as_is) & (swapped < 0.5 * as_is))
            v0 = self._warm_v0(previous) if len(views) == 2 else None
            if v0 is not None and (swaps[0] ^ swaps[1]).any():
                # A pair to swap in one view only, where the views agree as labelled: the
                # previous fit is what is wrong. (In both views at once, e.g. a detector
                # swap beside a whole-body relabelling, the views agree either way.)
                keep = self._views_agree_as_labelled(real, mirror, v0) & \
                    (swaps[0] ^ swaps[1])
                swaps = [s & ~keep for s in swaps]
            for (kp, _), swap in zip(views, swaps):
                if swap.any():  # the pairs are disjoint: all swapped at once
                    sa, sb = a[swap], b[swap]
                    kp[np.concatenate([sa, sb])] = kp[np.concatenate([sb, sa])]
                    count += int(swap.sum())
        elif mirror is not None:
            n = self._mirror_view_hint(obs)
            v0 = self.camera.K @ n
            mas = mirror[FLIP25]
            gate = self.w.get('epipolar_gate', 40.0) * person_scale(mirror)
            for a, b in FLIP25_PAIRS:
                if min(real[a, 2], real[b, 2], mas[a, 2], mas[b, 2]) <= 0:
                    continue
                d = epipolar_distance(real[[a, b, a, b], :2], mas[[a, b, b, a], :2], v0)
                if max(d[0], d[1]) > gate and max(d[2], d[3]) < gate:
                    ma, mb = FLIP25[a], FLIP25[b]
                    real[[a, b], 2] = 0.0
                    mirror[[ma, mb], 2] = 0.0
                    count += 1
        if count == 0:
            return obs, 0
        return Observation(real=real, mirror=mirror, image_size=obs.image_size,
                           stamp=obs.stamp, frame=obs.frame), count

    def _jumped(self, obs, pred):
        """Whether a view's detection is not the one the warm start fitted: its visible
        keypoints lie, in median, more than config ``jump_factor`` times the
        detection's size from the previous fit's projection. A pairing that changes the
        reflection it gives a track (a wrong pair on a crowd's first frame, put right on
        the next) is such a jump: warm-started across it, the fit kept the wrong pair's
        plane, 14-18 deg off, until a re-initialization 3 frames on (crowd bench seed 9, 2
        people: 188 / 168 / 146 mm PA-MPJPE on frames 0-2). A view near the projection
        with its left and right swapped has not jumped (crowd seed 3, 1 person, frame 40:
        a whole-body relabelling taken for a jump cost 15 frames over 90 mm)."""
        factor = float(self.config.get('jump_factor', 0.3))
        if factor <= 0:
            return False
        pred_real, pred_mirror = pred  # the previous fit's projections (_predict_2d)
        views = [(obs.real, pred_real)]
        if obs.mirror is not None and pred_mirror is not None:
            views.append((obs.mirror, pred_mirror))
        for kp, proj in views:
            seen = kp[:, 2] > 0
            if seen.sum() < 6:
                continue
            # (either labelling: a whole-body relabelling of the view is a swap, for
            # _correct_swaps, not another person)
            diff = kp[seen, :2] - proj[_AS_IS_AND_FLIPPED[:, seen]]     # (2, n, 2)
            off = fast.median(np.sqrt((diff * diff).sum(-1)), axis=1).min()
            if off > factor * 1000.0 * person_scale(kp):
                return True
        return False

    @staticmethod
    def _plane_np(state):
        """A state's mirror plane: (unit normal (3,), offset d), float64."""
        v = state['plane'].detach()[0].double().numpy()
        return v[:3] / max(float(np.sqrt(v[:3] @ v[:3])), 1e-9), float(v[3])

    def _warm_v0(self, state):
        """The mirror's vanishing point (3,) under a state's plane, or None."""
        if not fast.supports(self.form) or not self.form.has_plane:
            return None
        return self.camera.K @ self._plane_np(state)[0]

    def _views_agree_as_labelled(self, real, mirror, v0):
        """Per left/right pair (a, b) of FLIP25_PAIRS: True where this frame's two views,
        as labelled, meet on the mirror's epipolar lines (each within the gate) and with
        the pair swapped in one view they do not. (P,) bool.

        Such a pair is not swapped towards the previous fit: that fit is what is wrong. A
        basin with an arm swapped in one view (a detector swap at a cold start) predicts
        the swapped labels, so every later frame's right labels were "corrected" to it
        (seed 3's second person in a 3-person crowd: 116-142 mm PA for 16 frames)."""
        mas = mirror[FLIP25]                       # the reflection in real labels
        gate = self.w.get('epipolar_gate', 40.0) * person_scale(mirror)
        a, b = PAIR_A, PAIR_B

        def worst(pairs):  # (P,) the largest distance of the pairs seen, -1 if none is
            out = np.full(len(a), -1.0)
            for i, j in pairs:                     # (real joint, mirror-as-real joint)
                d = epipolar_distance(real[i, :2], mas[j, :2], v0)
                seen = (real[i, 2] > 0) & (mas[j, 2] > 0)
                out = np.where(seen, np.maximum(out, d), out)
            return out
        as_labelled, swapped = worst([(a, a), (b, b)]), worst([(a, b), (b, a)])
        return (as_labelled >= 0) & (as_labelled < gate) & (swapped > gate)

    def _predict_2d(self, state):
        """Projected BODY_25 keypoints of a state: real (25, 2), mirror (25, 2) or None.
        (The last fit's state: computed with its result, fit_frame's ``_predicted``.)"""
        if self._predicted is not None and self._predicted[0] is state:
            return self._predicted[1], self._predicted[2]
        if fast.supports(self.form):
            kp = self._keypoints_np(state)
            real = fast.project(kp, self.camera.K)
            if not self.form.has_plane:
                return real, None
            n, d = self._plane_np(state)
            return real, fast.project(reflect_points(kp, n, d)[FLIP25], self.camera.K)
        with torch.no_grad():
            kp = self.model(betas=state['betas'], body_pose=state['body_pose'],
                            global_orient=state['global_orient'],
                            transl=state['transl']).keypoints
            real = project(kp, self.K)[0].numpy().astype(np.float64)
            mirror = self.form.mirror_keypoints(self, state, kp)
            if mirror is None:
                return real, None
        return real, project(mirror, self.K)[0].numpy().astype(np.float64)

    def _maybe_reinitialize(self, obs, data, previous, state, cost):
        """Refit from scratch when the warm-started fit looks lost; keep the better fit.

        Two signs of a lost track: a cost spike (over 4x the stream's recent median), judged
        on the frame alone; or (reflect) several keypoints far from this frame's mirror
        triangulation -- a warm start can hold a wrong local minimum, e.g. an arm flipped
        while one view did not see it -- judged with the temporal terms, so a refit must
        also be plausible next to the previous frame.
        """
        spike = self._cold_pending or len(self._recent_costs) >= 3 and \
            cost > float(self.config.get('spike_factor', 10.0)) * float(
                fast.median(self._recent_costs))
        far = 0
        base = int(self.config.get('reinit_every', 1))
        interval = getattr(self, '_reinit_interval', base)
        if self.form.has_plane and self.seq_count - self._last_reinit_check >= interval:
            self._last_reinit_check = self.seq_count  # checked at most every N frames
            far = self._far_from_triangulation(obs, state)
        if not spike and far < 3:
            return state, cost, False, 0
        deferrals = getattr(self, '_spike_deferrals', 0)
        if spike and self.restart_gate is not None and deferrals < 5 and \
                not self.restart_gate(self):
            # A live stream whose frame budget holds no cold start now (restart_gate, as
            # for the checks): the warm fit stands and the cold start is tried on the next
            # frame, 5 frames at most (at 60 fps the budget never holds one). Ungated, one
            # crowd body's spike refit took 192 ms on a frame already 4 intervals late, and
            # the next 9 frames came out 0.3 s late.
            self._spike_deferrals = deferrals + 1
            self._cold_pending = deferred = True
            if far < 3:
                return state, cost, False, 0
            spike = False  # (the refit from this frame's triangulation still may run)
        else:
            deferred = False
            self._spike_deferrals = 0
        try:
            if spike:
                t_cold = time.perf_counter()
                cold, iters, cold_cost = self._solve(obs, self._data(obs), None)
                self._note_cold_ms(1000.0 * (time.perf_counter() - t_cold))
            else:
                cold, iters, cold_cost = self._refit_from_triangulation(obs, state, previous)
        except ValueError:
            # No cold start on this frame (too few keypoints seen in both views to
            # triangulate): the warm fit stands, and a cold start is tried again on the
            # next frame, as after a spike. Raised, it cost the frame and the track's warm
            # start (crowd seed 22, 3 people: a spike with 10 keypoints in both views, then
            # a cold start 261 mm PA-MPJPE off that the checks kept). Kept without the
            # retry, a lost track stayed lost (seed 18, 4 people: 100 -> 300 mm).
            self._cold_pending = True
            return state, cost, False, 0
        self._cold_pending = deferred
        if spike:
            better = cold_cost < cost
        else:
            prev = {k: v.detach() for k, v in previous.items()}
            with torch.no_grad():
                full_warm = float(self._objective(state, data, {}, prev)[0][0])
                full_cold = float(self._objective(cold, data, {}, prev)[0][0])
            better = full_cold < full_warm and self._far_from_triangulation(obs, cold) < far
        if not spike:
            # A refit the track kept refusing is not retried every N frames: the interval
            # doubles (to reinit_backoff x N) while refits are refused, back to N once one is
            # taken.
            cap = int(self.config.get('reinit_backoff', 8)) * base
            self._reinit_interval = base if better else min(2 * interval, cap)
        if better:
            return cold, cold_cost, True, iters
        return state, cost, False, iters

    def _check_due(self):
        """Whether an early-track check is due: the stream has fitted at least the next
        of ``restart_checks`` frames (a check deferred by ``restart_gate`` stays due), and
        the mirror normal is known (a calibration's prior). Without it the cold start fits
        its own frame's normal, cheaper on that frame than a warm fit held to the stream's
        plane but no better a body: a live stream whose calibration had not arrived
        restarted and ended at 31 mm against 15.5 offline (test/ros/test_pipeline.py)."""
        done = self._checks_done
        return done < len(self.restart_checks) and self.normal_prior is not None and \
            self.seq_count >= self.restart_checks[done]

    def _maybe_restart(self, raw, obs, data, state, cost):
        """The early-track check (config ``restart_checks``: after that many frames of a
        stream): a cold start on this frame's detections ``raw`` (as a cold start takes
        them: not swap-corrected towards the warm fit), both fits scored on them alone (no
        temporal or stream terms). When the cold start costs less than ``restart_margin``
        times the warm fit, the stream restarts from it (its running beta and plane
        forgotten): a stream whose first cold start went to a wrong basin otherwise kept
        it, and through its first shape window its scale (crowd bench seed 6: 76 mm
        PA-MPJPE for 50 frames, each costing 2-9x what the same person's fit from a good
        start did). Returns (state, cost, restarted, evaluations, obs, data)."""
        keep = self.seq_betas, self.seq_plane
        if self.fixed_betas is None:
            self.seq_betas = None
        self.seq_plane = None
        try:
            cold_obs, _ = self._correct_swaps(raw, None)
            cold_data = self._data(cold_obs)
            cold, evals, _ = self._solve(cold_obs, cold_data, None)
            # Scored on the keypoints neither start relabelled or dropped: a warm start's
            # swap correction (towards its own basin) and a cold start's epipolar drops
            # each favour their own fit (a detector swap the warm start undid made the cold
            # fit of it look 2x cheaper: test/ros/test_pipeline.py's stream restarted for
            # the worse).
            common = self._data(_unchanged(raw, obs, cold_obs))
            with torch.no_grad():
                warm_cost = float(self._objective(state, common, {}, None)[0][0])
                cold_cost = float(self._objective(cold, common, {}, None)[0][0])
        except ValueError:
            self.seq_betas, self.seq_plane = keep
            return state, cost, False, 0, obs, data
        margin = float(self.config.get('restart_margin', 0.5))
        if cold_cost < margin * warm_cost or (
                cold_cost < warm_cost and
                self._unexplained_misses(raw, cold) + 2 <= self._unexplained_misses(raw, state)):
            held = self.height, self.w  # (a stature the scene set, match_scale: the cold
            self.reset()                # fit's too)
            self.height, self.w = held
            return cold, cold_cost, True, evals, cold_obs, cold_data
        self.seq_betas, self.seq_plane = keep
        return state, cost, False, evals, obs, data

    def _unexplained_misses(self, obs, state, margin_px=10.0):
        """Limb joints (elbows, wrists, knees, ankles) a view did not detect although the
        state puts them where it would see them: in the image and nearer to that view than
        the torso (not behind it). Two fits that reproject alike can differ here: an arm
        seen only in the mirror, out of the real image, can be fitted into it at the same
        cost (crowd seed 8, 2 people: 130 mm PA-MPJPE against a cold start's 22)."""
        kp = self._keypoints_np(state)
        views = [(obs.real, kp)]
        if obs.mirror is not None:
            views.append((obs.mirror, reflect_points(kp, *self._plane_np(state))[FLIP25]))
        w, h = obs.image_size
        count = 0
        for det, pts in views:
            z = pts[:, 2]
            front = z < pts[finit.TORSO, 2].mean()
            uv = fast.project(pts, self.camera.K)
            inside = (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - margin_px) & \
                (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - margin_px) & (z > 0)
            miss = det[:, 2] <= 0
            count += int((miss & front & inside)[LIMB25].sum())
        return count

    def _far_from_triangulation(self, obs, state, far_m=0.2):
        """How many keypoints of the fit are far from this frame's mirror triangulation.

        Triangulates the keypoints seen in both views with the fitted plane normal, aligns
        the scale, and counts keypoints farther than ``far_m`` from the fit.
        """
        mirror_as_real = obs.mirror[FLIP25]
        both = (obs.real[:, 2] > 0) & (mirror_as_real[:, 2] > 0)
        n = unit(state['plane'][:, :3])[0].double().numpy()
        dist = epipolar_distance(obs.real[:, :2], mirror_as_real[:, :2], self.camera.K @ n)
        both &= dist < self.w.get('epipolar_gate', 40.0) * person_scale(obs.mirror)
        if both.sum() < 6:
            return 0
        X, _, _ = finit.triangulate_with_mirror(obs.real[both, :2], mirror_as_real[both, :2],
                                                self.camera.K, n)
        fit = self._keypoints_np(state)[both]
        scale = float((X * fit).sum() / max((X * X).sum(), 1e-12))
        return int((np.linalg.norm(scale * X - fit, axis=1) > far_m).sum())

    def _refit_from_triangulation(self, obs, state, previous):
        """A cheaper re-initialization: inverse kinematics from the current fit towards this
        frame's triangulated keypoints, then the warm stage. Returns (state, evals, cost)."""
        data = self._data(obs)
        n = unit(state['plane'][:, :3])[0].double().numpy()
        ref = self._keypoints_np(state)
        self._triangulate(obs, data, n, ref)  # scaled like the current fit
        refit = {k: v.detach().clone() for k, v in state.items()}
        evals = 0
        for stage in self.config['stages']['reflect_init']:
            evals += self._run_stage(refit, data, stage, None)
        prev = {k: v.detach() for k, v in previous.items()}
        for stage in self.config['stages']['reflect_warm']:
            evals += self._run_stage(refit, data, stage, prev)
        with torch.no_grad():
            cost = float(self._objective(refit, data, {}, None)[0][0])
        return refit, evals, cost


def _unchanged(raw, *others):
    """``raw`` with the confidence of every keypoint that any of ``others`` (observations
    of the same detections) moved or dropped set to 0, in each view."""
    real, mirror = raw.real.copy(), raw.mirror.copy()
    for o in others:
        real[np.any(o.real != raw.real, axis=1), 2] = 0.0
        mirror[np.any(o.mirror != raw.mirror, axis=1), 2] = 0.0
    return Observation(real=real, mirror=mirror, image_size=raw.image_size, stamp=raw.stamp,
                       frame=raw.frame)
