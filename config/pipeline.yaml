# Default node parameters (ros2 run mirror_pose_ros <node> --ros-args --params-file this).
keypoint_ingestion:
  ros__parameters:
    source: topic            # topic | folder
    folder: ""
    rate: 30.0
    format: body25           # body25 | coco17
    min_confidence: 0.1
    frame_id: camera_optical
    wait_for_subscribers: 0
mirror_calibration:
  ros__parameters:
    image_width: 1920
    image_height: 1080
    focal: 0.0               # 0: from edges_file, else assumed
    edges_file: ""
    assumed_focal_factor: 1.2
    update_every: 10
    frame_id: camera_optical
pose_fitting:
  ros__parameters:
    method: reflect          # reflect | paper | single
    model: ""                # SMPL file; empty: the embedded model
    height: 0.0              # subject's stature (m); 0: unknown
    reset_gap_s: 1.0
    mesh_every: 30
    mesh_faces: 4000
    frame_id: camera_optical
    shape_windows: true      # estimate beta over multi-frame windows (false: per frame)
    shape_lock_frames: 15    # then fix it from the first this many frames (0: windows all along)
    shape_worker: true       # ... by the offline shape pass over them, in a worker process
    shape_lock_delay_s: 0.3  # its beta applies this long (stamps) after the last of them, or later when done
    calibration_delay_s: 0.2 # a calibration stamped t applies from the frame stamped t + this
    queue_depth: 30           # observations queued while a fit runs (older ones dropped)
    skip_stale: true          # skip frames stale_frames intervals late (catch up)
    stale_frames: 1.5
mcap_recorder:
  ros__parameters:
    output: capture.mcap
    topics: [observation, camera_info, mirror/plane, fit/smpl, fit/joints3d,
             fit/mirror_joints3d, fit/mirror_plane, diagnostics]
mcap_player:
  ros__parameters:
    input: capture.mcap
    topics: [observation, camera_info, mirror/plane]
    rate: 1.0
    start_delay: 1.0
