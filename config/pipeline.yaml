# Default node parameters (ros2 run mirror_pose_ros <node> --ros-args --params-file this).
video_publisher:
  ros__parameters:
    source: ""               # a video file or a folder of images
    rate: 0.0                # 0: the clip's own frame rate
    loop: false
    compressed: false        # true: JPEG on image/compressed instead of image
    focal: 0.0               # >0 (or fov): also camera/camera_info
    fov: 0.0
    first_stamp: 0.0         # 0: the clock when playing starts
    frame_id: camera_optical
keypoint_detector:
  ros__parameters:
    backend: blazepose       # blazepose | onnx
    onnx_model: ""
    max_people: 2
    threads: 2
    image_topic: image       # and <image_topic>/compressed
    frame_id: ""             # empty: the image's
    reliable: false          # true: reliable depth 1 (raw images arrive whole)
keypoint_ingestion:
  ros__parameters:
    source: topic            # topic | folder
    folder: ""
    rate: 30.0
    format: body25           # body25 | coco17
    min_confidence: 0.1
    frame_id: camera_optical
    wait_for_subscribers: 0
    multi_person: true       # every pair with track ids (false: the best pair, 50 points)
mirror_calibration:
  ros__parameters:
    image_width: 1920
    image_height: 1080
    focal: 0.0               # 0: from edges_file, else assumed
    edges_file: ""
    scene_image: ""          # a frame of the camera: its lines give the focal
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
    shape: worker            # the stream's beta: worker | windows | running | per_frame
                             # (docs/live_pipeline.md, `ros2 param describe`)
    shape_frames: 15         # observations the shape pass (worker) or the lock (windows) takes
    shape_delay_s: 0.3       # worker: its beta applies this long (stamps) after the last of them
    calibration_delay_s: 0.2 # a calibration stamped t applies from the frame stamped t + this
    queue_depth: 30           # observations queued while a fit runs (older ones dropped)
    camera_wait_s: 5.0        # subscribe to observation once camera_info has a publisher,
                              # or after this long without one
    skip_stale: true          # skip frames stale_frames intervals late (catch up)
    stale_frames: 1.5
    catch_up_s: 1.0           # ... except in the stream's first second: fitted, not skipped
    catch_up_max_s: 3.0       # and after it until a frame is on time, up to this long
    catch_up_deadline: true   # first-second late frames skipped where the backlog (at the
                              # last frames' cost) would outlast catch_up_s
    max_ahead_s: 5.0          # refuse stamps this far ahead of the clock
    rewind_after: 5           # this many stamps before the latest in a row: a new timeline
    smooth_lag: 0             # 1: each fit a frame late, refitted between both neighbours
                              # (closer fits, a frame's latency more: docs/live_pipeline.md)
    tf: body                  # /tf frames body_<id>: body | joints (its skeleton too) | off
mcap_recorder:
  ros__parameters:
    output: capture.mcap
    topics: [observation, camera_info, mirror/plane, fit/smpl, fit/joints3d,
             fit/mirror_joints3d, fit/mirror_plane, diagnostics, /tf]
mcap_player:
  ros__parameters:
    input: capture.mcap
    topics: [observation, camera_info, mirror/plane]
    rate: 1.0
    start_delay: 1.0
