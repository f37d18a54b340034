# Parameters of the egomotion node (stage 1: the head camera's fixation point and image rotation; see docs/design.md).
egomotion:
  ros__parameters:
    estimator: ransac           # ransac | lmeds | lstsq (the study's pseudo-inverse, no outlier rejection) | homography
    max_corners: 200            # features tracked at once
    quality_level: 0.01         # Shi-Tomasi, relative to the best corner of each grid cell
    min_distance: 8.0           # px between features
    block_size: 7               # Shi-Tomasi neighbourhood, px
    win_size: 21                # Lucas-Kanade window, px
    max_level: 3                # Lucas-Kanade pyramid levels
    fb_threshold_px: 1.0        # forward-backward round-trip error allowed, px
    min_features: 100           # re-detect when fewer tracks survive
    min_inliers: 20             # fewer inliers: the frame is skipped, the fixation stays put
    ransac_threshold_px: 3.0    # ransac and homography
    refine_threshold_px: 0.5    # ransac and homography: tight refit that drops slow movers; 0 = off
    max_consecutive_skips: 5    # then tracking restarts from the current frame
    grid_cols: 4                # features are detected per cell of this grid
    grid_rows: 3
    skip_log_period_s: 5.0      # throttle of the "frame skipped" warning
    diagnostics_period_s: 1.0
