# Parameters of both nodes (ros2 launch place_recognition place_recognition.launch.py, or
# ros2 run place_recognition place_node --ros-args --params-file this.yaml). See docs/ros2.md "Parameters".
# /**/place_node: the node called place_node in any namespace (/place_node, /r1/place_node, ...).
/**/place_node:
  ros__parameters:
    model: ""               # model folder; "" = the bundled share/place_recognition/models/default
    method: ""              # oao, oaa, moaa, moaa-oof; "" = the model's default
    compressed: false       # true: sensor_msgs/CompressedImage on image/compressed
    # tau and temporal_gate are left to the model (each model's own, also after a model swap); set here,
    # they are yours and a swap keeps them
    # tau: 0.5              # confidence threshold (default: the model's tau for the method); run-time settable
    sift_timeout: 0.5       # s to wait for sift_node before deciding by CRFH alone; run-time settable
    # temporal_gate: 0.9    # unsure frames whose CRFH place the temporal filter backs this much skip SIFT;
                            # 0 = off (default: the model's gate for the method); run-time settable
    queue_size: 2           # frames waiting for CRFH; the oldest is dropped beyond it
    max_pending_sift: 8     # SIFT requests in flight
    sift_absent_after: 3    # SIFT timeouts in a row after which unsure frames are decided by CRFH (sift: absent)
    sift_probe_period: 2.0  # s between probes of an absent SIFT node
    debug_image: false      # publish ~/debug_image
    max_image_pixels: 2304000   # frames with more pixels (1920x1200) are refused as too large, before decoding
    # The camera subscription is reliable; for a best-effort camera (topic after remapping, e.g. image:=/cam):
    # qos_overrides:
    #   /cam:
    #     subscription:
    #       reliability: best_effort
    # and for its large frames (640x480 and up) the camera's process needs config/fastdds_large_frames.xml
    # (FASTRTPS_DEFAULT_PROFILES_FILE; see docs/ros2.md "Image QoS")
/**/sift_node:
  ros__parameters:
    model: ""               # must be the same model as place_node's (requests name its content hash)
    queue_size: 4           # requests waiting; the oldest is answered "overloaded" beyond it
    max_image_pixels: 2304000   # as place_node's: larger frames are answered "bad frame: too large"
