# Parameters of the learner node (bhr_learning). ~/train (std_srvs/Trigger) starts a job with these values
# (read at each call), ~/status (Trigger) reports it. The CLI (`learner stage1|stage2 --bag --out`) takes the
# same settings as options.
learner:
  ros__parameters:
    bag: ""                     # bag directory (or .mcap) to train from
    more_bags: [""]             # stage 1: further babbling bags learned together with bag; [""] = none
    stage: 1                    # 1: body schema (body_schema.yaml) | 2: limits and PONNET
    out: ""                     # output folder; "" = $BHR_RUN_DIR/stage<N>
    seed: 0
    readout: auto               # stage 1: auto = the readout the evidence supports
    period_s: 0.125             # stage 1: babbling period T (steps every T from each trial start)
    steps_per_trial: 0          # stage 1: at most this many steps per trial; 0 = until the trial ends
    alignment: nearest          # stage 1: nearest | linear | hold (datasets.Alignment)
    tolerance_s: 0.05           # stage 1: alignment tolerance
    time_source: header         # stage 1: header stamps | receive (bag times)
    epochs: 1000                # stage 2: PONNET epochs (the study: 1000)
    hidden: 100                 # stage 2: PONNET hidden neurons (the study: 100)
