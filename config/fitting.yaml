# Fitting weights and stage schedules (mirror_pose_ros.fitting.fitter).
# Units: reprojection residuals are pixels per 1000 px of the person's apparent height,
# so weights do not depend on image size or distance. Each prior weight w on a quantity
# with tolerated spread s is about (noise variance) / s^2, noise variance ~ 90 at 5 px/540 px.
weights:
  data_sigma: 100.0          # Geman-McClure scale of L_2d
  joint_limits: 10000.0
  pose_l2: 20.0              # pull of body_pose towards the reference pose
  betas: 40.0                # shape prior ||beta||^2 (or towards the sequence's mean)
  height: 5000000.0          # (stature(beta) - known height)^2, metres, when --height is given
  scene_height: 20000.0      # the same for a stature from the scene's mirror offset (several
                             # people: scene.py, offline.scene_statures), ~7 mm
  normal_prior: 20000.0      # ||n x n_prior||^2 towards the vanishing-point normal (reflect)
  mirror_symmetry: 3000.0    # L_s (paper-nonormal, paper)
  mirror_normal: 3000.0      # L_n (paper)
  paper_pose_l2: 20.0        # L_p of the paper formulations, towards the initial estimate
  smooth_pose: 3000.0        # ||theta_t - theta_(t-1)||^2 in sequences
  smooth_transl: 50000.0     # ||T_t - T_(t-1)||^2, metres
  sequence_shape: 2000.0     # pull of betas and the plane towards the sequence's running mean
  kp3d: 1000000.0            # 3D keypoint stage of the reflect initialization, metres^2
  kp3d_sigma: 0.5            # its Geman-McClure scale, metres (epipolar gating removed outliers)
  epipolar_gate: 40.0        # a pair farther than this from its line through v0 is not
                             # triangulated (px per 1000 px of the reflection's height)

# How the paper-* formulations start: 'triangulation' (the mirror triangulation that
# reflect starts from: the formulations then differ in their objective only) or
# 'single-view' (each body from its own view, as with a per-view CNN in the paper).
paper_init: triangulation
# The solver. analytic (default): the reflect and single objectives with analytic
# Jacobians in numpy (fitting/fast.py), ~1 evaluation per step; differences: the torch
# path, forward differences in one batched call (the paper formulations always use it).
solver: analytic
blas_threads: 1           # BLAS threads of the process (0: leave them); see fast.py
# Warm starts at constant velocity: this fraction of the last frame-to-frame change is
# added to the previous solution (0: start from it). Measured no fewer steps on the
# bench's clips (docs/benchmarks.md), so off by default.
warm_velocity: 0.0
shape_every: 5            # frames between beta refinements in sequences
reinit_every: 5           # the track check (and a re-initialization) at most every N frames
spike_factor: 10.0       # a frame costing this many times the recent median is refitted cold
jump_factor: 0.3          # a view this far from the warm start (median, x its size): cold start
# reflect streams: after this many frames, a cold start on the frame is scored against the
# warm fit (on the frame alone); costing less than restart_margin x the warm fit, the
# stream restarts from it, its beta and plane forgotten (tracking.py _maybe_restart).
restart_checks: [3, 10]
# The tracks of a scene (fitting/scene.py: crowds, live and in the crowd bench) from frame 1
# too: a cold start that sees a limb by one view a joint, the elbow in one and the wrist in
# the other, can land 300-600 mm off with 3 px residuals in both, and warm frames kept it
# there until frame 3. Crowd bench PA-MPJPE, 2 / 3 / 4 people, seeds 0-11: 19.5 / 21.0 /
# 23.0 -> 19.3 / 20.6 / 22.9 mm; held out 12-23: 28.0 / 37.4 / 32.0 -> 25.8 / 34.0 / 30.1;
# ms a frame +15-20%. Not for a one-person stream: test_pipeline's live clip (seed 3,
# calibration still settling at frame 1) restarted there and its MPJPE went 17.6 -> 31.0
# mm (MRPE 168 -> 353: the restart forgets beta and plane).
scene_restart_checks: [1, 3, 10]
restart_margin: 0.5
# reflect sequences: one beta and plane fitted jointly to `frames` frames spread over the
# last `span` (their poses fixed), every `every` frames and first once `first` frames are
# in; the shape prior counted once; between windows beta is fixed. The solve (at most
# `iters` steps) runs `steps` steps a frame, so no frame pays for all of it. `frames: 0`
# turns it off (then `shape_every` applies). `lock_after: N` (live streams, node parameter
# shape_lock_frames): once N frames are in, the last window's beta is fixed for good.
shape_window: {frames: 6, first: 3, every: 10, span: 30, iters: 6, steps: 2, lock_after: 0}
# fit_sequence (offline sequences, the bench's reflect-seq): a first pass over this many
# frames estimates beta; then every frame is fitted with that beta (0: off, beta evolves
# as in a live stream).
shape_first: 15
# fit_sequence: also fit the frames in reverse order and keep, per frame, the pass of lower
# cost (a wrong cold start early in a clip no longer carries forward). Doubles the time.
# The costs are compared summed over the frames within `sequence_backward_window` of each
# frame: fewer switches between the passes (seeds 0-3, 5: 245 -> 89), so fewer seams.
sequence_backward: true
sequence_backward_window: 2
# Offline clips (mirror-pose fit, the crowd bench's --offline rows): after the pass, each
# track's frames refitted between both neighbours (fitting/smoother.py): `sweeps` passes
# over the clip, `iters` steps a frame, the temporal terms at `weight` x the stream's,
# the pose components whose keypoints one view or none saw held up to 1 + `hidden_gain`
# x harder (sweeps: 0 turns it off). Crowd bench PA-MPJPE, seeds 0-5, 1 / 3 people: 14.6
# / 19.9 -> 11.8 / 14.6 mm; held out (12-23) 20.3 / 34.5 -> 16.8 / 28.9 (docs/benchmarks.md).
sequence_smooth: {sweeps: 4, iters: 4, weight: 2.0, hidden_gain: 3.0}

# Reflect cold starts: the root hypotheses (torso / legs alignment) and which of them the
# inverse-kinematics stage (reflect_init) runs from. closed-form (default): from the one
# whose limbs, pointed at the triangulated keypoints in closed form (fitting/ik.py), fit
# them better: one IK run, not two (cold starts 48 -> 39 ms here, the same fits on the
# speed bench's clips, docs/benchmarks.md). fit-each: from each, the best kept.
hypothesis_select: closed-form

stages:
  # Cold start: a frame with no previous solution.
  # reflect: run from the root hypotheses (hypothesis_select above), the best is kept.
  reflect_init:
    - {name: triangulated-3d, params: [global_orient, transl, body_pose], iters: 15, data3d: true}
  # (without the pose stage, one shape stage of 12: cold starts 20% faster, per-frame
  # accuracy the same, but sequences 2-8% worse on seeds 0-3: kept, docs/benchmarks.md)
  # (rel_tol: the stage stops once a step lowers the cost by less than that fraction:
  # cold starts 12% faster, per-frame fits the same. The shape stage at 1e-3 too: 21%
  # faster, but sequences 1.5-8.6% worse in MPJPE: their stature follows the first cold
  # start's beta. docs/benchmarks.md)
  reflect:
    - {name: root-plane, params: [global_orient, transl, plane], iters: 6, rel_tol: 1.0e-3}
    - {name: pose, params: [global_orient, transl, body_pose, plane], iters: 10, rel_tol: 1.0e-3}
    - {name: shape, params: [global_orient, transl, body_pose, plane, betas], iters: 10, rel_tol: 1.0e-4}
  paper:
    - {name: root, params: [global_orient, transl, mirror_orient, mirror_transl], iters: 8}
    - {name: pose, params: [global_orient, transl, mirror_orient, mirror_transl, body_pose], iters: 12}
    - {name: shape, params: [global_orient, transl, mirror_orient, mirror_transl, body_pose, betas], iters: 10}
  single:
    - {name: root, params: [global_orient, transl], iters: 8}
    - {name: pose, params: [global_orient, transl, body_pose], iters: 12}
    - {name: shape, params: [global_orient, transl, body_pose, betas], iters: 10}
  # Warm start from the previous frame's solution (sequences, the live pipeline).
  # Sequences refine beta (one per stream, through its running mean) every
  # `shape_every` frames; the frames between keep it fixed.
  reflect_warm:
    # (analytic solver: two exact Gauss-Newton steps; 4 fitted noise more, docs/benchmarks.md)
    - {name: warm, params: [global_orient, transl, body_pose, plane], iters: 2, rel_tol: 1.0e-3, broyden: true}
  reflect_warm_shape:
    - {name: warm-shape, params: [global_orient, transl, body_pose, plane, betas], iters: 4}
  paper_warm:
    - {name: warm, params: [global_orient, transl, mirror_orient, mirror_transl, body_pose], iters: 4}
  paper_warm_shape:
    - {name: warm-shape, params: [global_orient, transl, mirror_orient, mirror_transl, body_pose, betas], iters: 4}
  single_warm:
    - {name: warm, params: [global_orient, transl, body_pose], iters: 4}
  single_warm_shape:
    - {name: warm-shape, params: [global_orient, transl, body_pose, betas], iters: 4}
  # Single-view root hypotheses (single and paper initialization).
  hypotheses:
    - {name: root-hypotheses, params: [global_orient, transl], iters: 8, torso_only: true}
