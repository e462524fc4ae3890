# The default chain, per sequence: ingest -> reference -> ee-tag -> track (forward and reverse) -> score,
# then the paper-style dataset tables. `make demo` runs it:
#
#   rtd run pipelines/default.yaml --data demo/data --sources demo/raw --jobs 2
#
# Sources: one folder per sequence, as `rtd synth OUT/<name>` writes it: <name>/ (the bag), masks/{left,right}/,
# truth.parquet (the calibrated start and end poses come from it, and the ee-tag mount). Format: pipelines/README.md.
rtd_pipeline: 1
name: default
description: ingest, AprilTag reference, tag mount, adaptive 5-iteration tracking forward and reverse, scores

sources:
  dir: sources                 # DATASET/sources/<name>/; `rtd run --sources DIR` points elsewhere
  require: ["${seq}", masks, truth.parquet]

axes:
  variant:                     # the tracker settings; pipelines/paper-ablation.yaml widens this matrix
    matrix: {mode: [adaptive], iters: [5], resolution: [full]}
    id: "${mode}-${iters}it-${resolution}"
  direction:
    - {id: forward, flag: "", suffix: ""}
    - {id: reverse, flag: --reverse, suffix: -rev}

stages:
  ingest:
    description: the ROS bag -> H.264 stereo video and validated tables
    cmd: rtd ingest ${source}/${seq} --out ${seqdir} --sync-tolerance ${params.sync_tolerance_ms} --force
    params: {sync_tolerance_ms: 5.0}
    inputs: ["${source}/${seq}"]
    outputs:
      - ${seqdir}/meta.json
      - ${seqdir}/frames.parquet
      - ${seqdir}/joints.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/tf.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4

  reference:
    description: AprilTag stereo-PnP reference poses
    cmd: >-
      rtd reference ${seqdir} --tag-id ${params.tag_id} --tag-size ${params.tag_size} --detector ${params.detector}
      --force
    params: {tag_id: 0, tag_size: 0.06, detector: pupil}
    inputs:
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
    outputs: ["${seqdir}/reference.parquet", "${seqdir}/reference_summary.json"]

  ee_tag:
    description: the tag mount T_ee_tag from the reference and the synthetic truth's T_cam_base
    cmd: rtd ee-tag ${seqdir} --poses ${source}/truth.parquet --tag-size ${params.tag_size} --out ${seqdir}/ee_tag.json --force
    params: {tag_size: 0.06}
    inputs:
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${source}/truth.parquet
    outputs: ["${seqdir}/ee_tag.json"]

  track:
    description: the stereo differentiable-rendering tracker from the calibrated start (reverse - the end)
    foreach: [sequence, variant, direction]
    cmd: >-
      rtd track ${seqdir} --masks ${source}/masks --init ${source}/truth.parquet --tag-plate ${seqdir}/ee_tag.json
      --mode ${params.mode} --iters ${params.iters} --resolution ${params.resolution} ${direction.flag}
      --name ${variant.id}${direction.suffix} --force
    params: {mode: "${variant.mode}", iters: "${variant.iters}", resolution: "${variant.resolution}"}
    inputs:
      - ${seqdir}/meta.json
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
      - ${source}/masks
      - ${source}/truth.parquet
      - ${seqdir}/ee_tag.json      # the tag plate, rendered as an occluder
    outputs: ["${seqdir}/tracks/${variant.id}${direction.suffix}"]
    resources: {cpus: 1, gpus: 0}   # gpus: 1 asks Ray for a GPU per tracking task

  score:
    description: per-frame errors against the AprilTag reference, the paper's statistics, plots
    foreach: [sequence, variant, direction]
    cmd: >-
      rtd score ${seqdir} --track ${variant.id}${direction.suffix} --ee-tag ${seqdir}/ee_tag.json
      --truth ${source}/truth.parquet --plots --force
    inputs:
      - ${seqdir}/tracks/${variant.id}${direction.suffix}
      - ${seqdir}/ee_tag.json
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${source}/truth.parquet
    outputs: ["${seqdir}/scores/${variant.id}${direction.suffix}"]

  tables:
    description: the paper-style tables (forward / reverse / combined) over every sequence, methods side by side
    foreach: []
    cmd: rtd score ${data} --tracks ${all.variant.id} --plots --force
    inputs: ["${seqdir}/scores/${variant.id}${direction.suffix}"]   # every sequence, variant and direction
    outputs: ["${data}/scores"]

  report:
    description: the HTML report (tables, per-sequence plots, overlay videos), opens from disk
    foreach: []
    cmd: rtd report ${data} --tracks ${all.variant.id} --out ${data}/report --force
    inputs:
      - ${data}/scores
      - ${seqdir}/tracks/${variant.id}${direction.suffix}
    outputs: ["${data}/report"]
