"""Cold starts from one frame, mixed into :class:`~mirror_pose_ros.fitting.fitter.
MirrorFitter`: the two views triangulated through the mirror (reflect, and the paper
formulations by default) or root hypotheses of one view (single), then inverse kinematics
and staged fitting."""

import cv2
import numpy as np
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.fitting import fast, init as finit
from mirror_pose_ros.fitting.ik import limb_ik
from mirror_pose_ros.fitting.formulations import FLIP25, SINGLE
from mirror_pose_ros.fitting.state import Data
from mirror_pose_ros.geometry.intrinsics import normal_from_vp
from mirror_pose_ros.geometry.mirror import matrix_to_axis_angle
from mirror_pose_ros.geometry.vanishing import correspondence_lines, epipolar_distance, \
    estimate_vanishing_point, vanishing_point

TORSO_MASK = np.zeros(25, dtype=bool)
TORSO_MASK[finit.TORSO] = True
LEGS_MASK = np.zeros(25, dtype=bool)
LEGS_MASK[finit.LEGS] = True


class ColdStart:
    """Starting states without a previous frame."""

    def _new_state(self, orient, transl):
        s = {
            'betas': torch.zeros(1, self.model.num_betas),
            'global_orient': torch.as_tensor(orient, dtype=torch.float32).reshape(1, 3),
            # The inverse-kinematics stage starts from SMPL's zero pose: its straight limbs
            # reach the triangulated joints without passing a bent-elbow local minimum.
            'body_pose': torch.zeros(1, 69),
            'transl': torch.as_tensor(transl, dtype=torch.float32).reshape(1, 3),
        }
        if self.seq_betas is not None:
            s['betas'] = self.seq_betas.clone()
        return s

    def _mirror_view_hint(self, obs):
        """Normal and plane to start from: the sequence's plane, the prior, or this frame."""
        if self.seq_plane is not None:
            n = self.seq_plane[:3].numpy().astype(np.float64)
            return n / np.linalg.norm(n)
        if self.normal_prior is not None:
            return self.normal_prior
        both = (obs.real[:, 2] > 0) & (obs.mirror[FLIP25, 2] > 0)
        if both.sum() < 2:
            raise ValueError('fewer than 2 keypoints visible in both views')
        # RANSAC, not least squares: one swapped or outlying pair tilted the least-squares
        # v0 by 10-45 deg (seeds 0-5, 10 frames each: max 45 deg -> 2.3 deg), and a cold
        # start from such a plane lands far off (seed 3: 377 mm MPJPE for 8 frames).
        try:
            v0 = estimate_vanishing_point(
                obs.real[both, :2], obs.mirror[FLIP25][both, :2],
                np.minimum(obs.real[both, 2], obs.mirror[FLIP25][both, 2])).v
        except ValueError:  # all segments too short or parallel: the least-squares point
            lines = correspondence_lines(obs.real[both, :2], obs.mirror[FLIP25][both, :2])
            v0 = vanishing_point(lines, np.minimum(obs.real[both, 2],
                                                   obs.mirror[FLIP25][both, 2]))
        return normal_from_vp(v0, self.camera.K)

    def _cold_start(self, obs, data):
        """A start from this frame alone: (state, evaluations)."""
        return self.form.cold_start(self, obs, data)

    def _triangulate(self, obs, data, normal, ref):
        """Triangulate the keypoints seen in both views (epipolar-gated) into data.X3d.

        Scaled to the reference body ``ref`` (25, 3). Returns (points (25, 3), valid (25,)
        bool, plane offset d), in metres.
        """
        mirror_as_real = obs.mirror[FLIP25]
        both = (obs.real[:, 2] > 0) & (mirror_as_real[:, 2] > 0)
        # Epipolar gate: drop pairs off their line through v0 (swaps, outliers).
        v0 = self.camera.K @ normal
        dist = epipolar_distance(obs.real[:, :2], mirror_as_real[:, :2], v0)
        gate = self.w.get('epipolar_gate', 40.0) * float(data.scale_mirror[0])
        consistent = both & (dist < gate)
        for candidate in (consistent, both):  # the gated set, else all pairs
            if candidate.sum() < 4:
                continue
            conf = np.minimum(obs.real[candidate, 2], mirror_as_real[candidate, 2])
            X, d, _ = finit.triangulate_with_mirror(obs.real[candidate, :2],
                                                    mirror_as_real[candidate, :2],
                                                    self.camera.K, normal, conf)
            full = np.zeros((25, 3))
            full[candidate] = X
            try:
                scale = finit.body_scale(full, ref, candidate)
            except ValueError:
                continue
            break
        else:
            raise ValueError('too few keypoints visible in both views to triangulate a body')
        full *= scale
        w3d = np.zeros(25)
        w3d[candidate] = conf
        data.X3d = torch.as_tensor(full, dtype=torch.float64)[None]
        data.w3d = torch.as_tensor(w3d, dtype=torch.float64)[None]
        return full, candidate.copy(), d * scale

    def _reflect_init(self, obs, data, form):
        """The reflect cold start (``form``: the formulation whose stages it runs):
        triangulate, root hypotheses, inverse kinematics; the best state (B = 1)."""
        normal = self._mirror_view_hint(obs)
        if self.seq_betas is not None:
            with torch.no_grad():
                ref = self.model(betas=self.seq_betas).keypoints[0].numpy().astype(np.float64)
        else:
            ref = self.rest_kp
        full, valid, d = self._triangulate(obs, data, normal, ref)
        # Root hypotheses: the rest body aligned on the torso, or on the pelvis and legs (a
        # bent-over body aligned on its torso has its legs in the air); an inverse-
        # kinematics stage on the triangulated keypoints from each, keeping the best, or
        # from the one whose closed-form limbs fit better (hypothesis_select).
        hyps = []
        for mask in (TORSO_MASK, LEGS_MASK):
            part = valid & mask
            if part.sum() < 3:
                continue
            rot, t = finit.robust_kabsch(ref[part], full[part])
            orient = cv2.Rodrigues(rot)[0].reshape(3)
            hyps.append(self._new_state(orient, t + rot @ self.rest_root - self.rest_root))
        if not hyps:
            raise ValueError('too few triangulated torso or leg keypoints')
        # Where the triangulated points leave the root's facing open, alternatives too, told
        # apart from the data's own alignment by the whole objective (both views)
        others = self._weak_root_alternatives(rot, t, ref, full, valid)
        hyps += others
        plane = self.seq_plane.clone()[None] if self.seq_plane is not None else \
            torch.tensor([[*normal, d]], dtype=torch.float32)
        if len(hyps) > 1 and not others and \
                self.config.get('hypothesis_select', 'closed-form') == 'closed-form':
            costs = [self._closed_form_cost(h, plane, data, full, valid, form) for h in hyps]
            hyps = [hyps[int(np.argmin(costs))]]  # (the first of equal costs)
        state = {k: torch.cat([h[k] for h in hyps]) for k in hyps[0]}  # (H, ...) rows
        state['plane'] = plane.expand(len(hyps), -1).clone()
        for stage in self.config['stages']['reflect_init']:
            self._run_stage(state, data, stage, None, per_row=True, form=form)
        best = 0
        if others:
            best = self._kept_or_alternative(state, data, form)
        elif len(hyps) > 1:  # (one hypothesis left: nothing to compare)
            with torch.no_grad():
                cost = self._objective(state, data, {'data3d': True}, None, form=form)[0]
            best = int(torch.argmin(cost))  # the first of equal costs, as before
        return {k: v[best:best + 1].detach().clone() for k, v in state.items()}

    def _weak_root_alternatives(self, rot, t, ref, full, valid):
        """Other root hypotheses where the triangulated keypoints ``full[valid]`` fix the
        root's facing weakly (rot, t: the last alignment made, the rest body ``ref`` on
        them):
        * no torso seen in both views: the legs' alignment turned half round
          (:meth:`_turned_round`);
        * no hip and no legs (a reflection seen by its head and shoulders): the neck and
          shoulders are a line, the rotation about it free; the four upright facings,
          their visible keypoints' centroid on the triangulated one. (Crowd seed 8, 4
          people, person 0, frames 21-26: the torso's alignment ended with the real view
          off by 80-140 px and PA-MPJPE 300-370 mm; from the facings, 3-6 px and 40-90.)
        Returns a list of states (B = 1), empty where the data's alignment stands alone."""
        if (valid & TORSO_MASK).sum() < 3:
            return [self._turned_round(rot, t, ref, full, valid & LEGS_MASK)]
        hips = [kpfmt.BODY25.index(n) for n in ('mid_hip', 'right_hip', 'left_hip')]
        if valid[hips].any() or (valid & LEGS_MASK).sum() >= 3:
            return []
        c_full, c_ref = full[valid].mean(0), ref[valid].mean(0)
        out = []
        for r_up in finit.upright_root_hypotheses():
            t_up = c_full - r_up @ c_ref
            out.append(self._new_state(cv2.Rodrigues(r_up)[0].reshape(3),
                                       t_up + r_up @ self.rest_root - self.rest_root))
        return out

    def _turned_round(self, rot, t, ref, full, part):
        """The root hypothesis rot, t (the rest body ``ref`` aligned on the triangulated
        ``full[part]``) turned half round about the body's up axis through their centroid.
        (Crowd seed 9, 3 people, person 2, frame 0: their back to the camera, the
        reflection seen by the legs and one arm only; the legs' alignment faced 133 deg
        off, PA-MPJPE 110 mm, and the track stayed there. Turned round: 7 deg, 28 mm.)"""
        neck, hip = kpfmt.BODY25.index('neck'), kpfmt.BODY25.index('mid_hip')
        up = rot @ (ref[neck] - ref[hip])
        up /= max(np.linalg.norm(up), 1e-9)
        centre = full[part].mean(0)
        half = cv2.Rodrigues(up * np.pi)[0]
        r2, t2 = half @ rot, half @ (t - centre) + centre
        return self._new_state(cv2.Rodrigues(r2)[0].reshape(3),
                               t2 + r2 @ self.rest_root - self.rest_root)

    def _kept_or_alternative(self, state, data, form, margin=0.5):
        """Of the data's alignment (row 0) and the alternatives (rows 1...), after the IK
        stage: all fitted to both views (the formulation's cold stages, each row on its
        own), and the best alternative kept only when it costs under ``margin`` x row 0:
        where the views cannot tell them apart, the data's own alignment stands. (Picked
        on the IK stage's state alone, the legs turned round won at twice the cost, and
        once at 2% less, 129 mm off against 49: crowd seeds 5 and 18, 4 people.) Runs
        the stages on ``state`` in place; returns the row kept."""
        for stage in self.config['stages'][form.family]:
            self._run_stage(state, data, stage, None, per_row=True, form=form)
        with torch.no_grad():
            cost = self._objective(state, data, {}, None, form=form)[0]
        alt = 1 + int(torch.argmin(cost[1:]))
        return alt if float(cost[alt]) < margin * float(cost[0]) else 0

    def _closed_form_cost(self, hyp, plane, data, full, valid, form):
        """The triangulated-3d cost of a root hypothesis with its limbs pointed at the
        triangulated keypoints in closed form (:func:`.ik.limb_ik`, clipped to the joint
        limits): how config ``hypothesis_select: closed-form`` tells the hypotheses apart
        before any fit. (The IK stage then starts from the rest pose: starting it from the
        closed-form pose led more often to a wrong basin, docs/benchmarks.md.)"""
        s = fast.state_row(hyp)
        pose = limb_ik(fast.kinematics_of(self.model64), s['betas'], s['global_orient'],
                       s['transl'], full, valid)
        lo, hi, _ = self.limits_np
        posed = dict(hyp, body_pose=torch.as_tensor(np.clip(pose, lo, hi),
                                                   dtype=torch.float32)[None],
                     plane=plane.clone())
        return float(self._objective(posed, data, {'data3d': True}, None, form=form)[0][0])

    def _single_view_init(self, kp, kp_t, scale):
        """Root hypotheses (four facings) for one view; keep the best after a short fit."""
        hyps = finit.upright_root_hypotheses()
        depth = finit.depth_from_torso(kp, self.camera.K, torso_length_m=0.52)
        hip = kpfmt.BODY25.index('mid_hip')
        centre = kp[hip, :2] if kp[hip, 2] > 0 else kp[kp[:, 2] > 0, :2].mean(0)
        ray = np.linalg.solve(self.camera.K, np.array([centre[0], centre[1], 1.0]))
        root = ray * depth
        b = len(hyps)
        orient = matrix_to_axis_angle(torch.as_tensor(hyps))
        state = {
            'betas': torch.zeros(b, self.model.num_betas),
            'global_orient': orient.float(),
            'body_pose': self.neutral.expand(b, -1).clone(),
            'transl': torch.as_tensor(np.tile(root - self.rest_root, (b, 1)),
                                      dtype=torch.float32),
        }
        data = Data(real=kp_t.expand(b, -1, -1), mirror=None, scale_real=scale.expand(b),
                    scale_mirror=scale.expand(b))
        iters = 0
        for stage in self.config['stages']['hypotheses']:  # scored on this view alone
            iters += self._run_stage(state, data, stage, None, per_row=True, form=SINGLE)
        with torch.no_grad():
            total, _ = self._objective(state, data, {'torso_only': True}, None, form=SINGLE)
        best = int(torch.argmin(total))
        return {k: v[best:best + 1].detach().clone() for k, v in state.items()}, iters
