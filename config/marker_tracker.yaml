# Parameters of the marker_tracker node (stages 2, 3: hand markers; see docs/design.md).
# HSV boxes in OpenCV's scale (H 0..180, S and V 0..255), 6 integers per box: h s v low, h s v high.
# Red wraps at 0/180, so it needs two boxes.
marker_tracker:
  ros__parameters:
    colors: [red, green]        # any other name needs <name>.hsv_ranges here
    red.hsv_ranges: [0, 120, 70, 10, 255, 255, 170, 120, 70, 180, 255, 255]
    green.hsv_ranges: [40, 100, 60, 85, 255, 255]
    min_area_px: 60             # blob area gates (sit camera: markers 30-70 px across, 700-3800 px)
    max_area_px: 6000
    max_jump_px: 80.0           # largest centroid move per frame
    max_size_change: 0.35       # largest relative size change per frame
    min_roundness: 0.3          # area / smallest enclosing circle (disc 1, half disc 0.5)
    start_roundness: 0.6        # a new track starts only on a blob this round
    open_px: 3                  # morphological open / close kernels, px
    close_px: 5
    distractor_memory_frames: 300  # static same-colour blobs stay excluded this long after last seen
