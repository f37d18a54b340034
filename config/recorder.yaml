# Parameters of the recorder node (bhr_learning). Records topics RAW into a rosbag2 (metadata v9) MCAP bag.
recorder:
  ros__parameters:
    output: ""                  # bag directory; "" = $BHR_RUN_DIR/bags/recording_<time>, else ./rosbag2_<time>
    topics: [""]                # [""] = every (non-hidden) topic seen in the graph, checked every discovery_period_s
    split_size_mb: 0.0          # new .mcap file in the same bag after this many MB; 0 = no split
    split_duration_s: 0.0       # new .mcap file after this much bag time; 0 = no split
    storage: mcap               # only mcap
    chunk_size_kb: 1024         # a crash loses at most one chunk: chunk_size_kb or chunk_period_s of data
    chunk_period_s: 0.5
    compression: ""             # MCAP chunk compression: "" (none), zstd or lz4; bhr demo --record-images uses lz4
    fsync: true                 # fsync each chunk (survives power loss, not only SIGKILL)
    queue_size_mb: 256          # writer-thread queue bound; messages beyond it are dropped and counted
    qos_depth: 100              # history depth of each recording subscription
    discovery_period_s: 0.5
    metadata_period_s: 2.0      # metadata.yaml rewritten at most this often while recording (counts what is on disk)
