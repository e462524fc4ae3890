# The default chain, per sequence, with no ground truth: ingest -> reference -> calibrate the static start and end
# frames -> ee-tag from the start calibration -> track forward from the start calibration and in reverse from the
# end one -> fuse the two per frame -> score against the AprilTag reference, then the paper-style dataset tables
# and the HTML report. A sequence with a truth.parquet (rtd synth) is also scored against it (an extra: nothing
# upstream reads it). `make demo` runs it:
#
#   rtd run pipelines/default.yaml --data demo/data --sources demo/raw --jobs 2
#
# Sources: one folder per sequence, as `rtd synth OUT/<name>` writes it: <name>/ (the bag) and masks/{left,right}/
# (the segmentation; a real recording's come from a segmenter). Format: pipelines/README.md.
rtd_pipeline: 1
name: default
description: ingest, AprilTag reference, static calibrations, tag mount, robust tracking forward and reverse, fusion, scores

sources:
  dir: sources                 # DATASET/sources/<name>/; `rtd run --sources DIR` points elsewhere
  require: ["${seq}", masks]

axes:
  variant:                     # the tracker settings; pipelines/paper-ablation.yaml widens this
    - {id: robust-full, preset: robust, resolution: full}
  direction:
    - {id: forward, flag: "", suffix: "", init: calib_start.json, final: calib_end.json}
    - {id: reverse, flag: --reverse, suffix: -rev, init: calib_end.json, final: calib_start.json}
  end:                         # the static ends calibrated
    - {id: start, file: calib_start.json}
    - {id: end, file: calib_end.json}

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
    params: {tag_id: 0, tag_size: 0.06, detector: opencv}
    inputs:
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
    outputs: ["${seqdir}/reference.parquet", "${seqdir}/reference_summary.json"]

  calibrate:
    description: static T_cam_base and the masks' edge bias of the first / last frames (depth, ICP, rendering)
    foreach: [sequence, end]
    cmd: >-
      rtd calibrate ${seqdir} --masks ${source}/masks --frames ${end.id} --static-count ${params.static_count}
      --out ${seqdir}/${end.file} --force
    params: {static_count: 5}
    inputs:
      - ${seqdir}/meta.json
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
      - ${source}/masks
    outputs: ["${seqdir}/${end.file}"]

  ee_tag:
    description: the tag mount T_ee_tag from the reference and the start calibration (its frames)
    cmd: rtd ee-tag ${seqdir} --poses ${seqdir}/calib_start.json --tag-size ${params.tag_size} --out ${seqdir}/ee_tag.json --force
    params: {tag_size: 0.06}
    inputs:
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${seqdir}/calib_start.json
    outputs: ["${seqdir}/ee_tag.json"]

  track:
    description: the robust stereo tracker from the start calibration (reverse - from the end one)
    foreach: [sequence, variant, direction]
    cmd: >-
      rtd track ${seqdir} --masks ${source}/masks --init ${seqdir}/${direction.init} --tag-plate ${seqdir}/ee_tag.json
      --preset ${params.preset} --resolution ${params.resolution} ${direction.flag}
      --name ${variant.id}${direction.suffix} --force
    params: {preset: "${variant.preset}", resolution: "${variant.resolution}"}
    inputs:
      - ${seqdir}/meta.json
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
      - ${source}/masks
      - ${seqdir}/${direction.init}
      - ${seqdir}/ee_tag.json      # the tag plate, rendered as an occluder
    outputs:   # the files, not the folder: rtd report adds its overlays there, and they are no output of tracking
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/poses.parquet
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/meta.json
    resources: {cpus: 1, gpus: 0}   # gpus: 1 asks Ray for a GPU per tracking task

  fuse:
    description: per frame the better of the forward and the reverse track (quality flag, then loss)
    foreach: [sequence, variant]
    cmd: >-
      rtd fuse ${seqdir} --forward ${variant.id} --reverse ${variant.id}-rev --name ${variant.id}-fused --force
    inputs:
      - ${seqdir}/tracks/${variant.id}/poses.parquet
      - ${seqdir}/tracks/${variant.id}/meta.json
      - ${seqdir}/tracks/${variant.id}-rev/poses.parquet
      - ${seqdir}/tracks/${variant.id}-rev/meta.json
    outputs: ["${seqdir}/tracks/${variant.id}-fused/poses.parquet", "${seqdir}/tracks/${variant.id}-fused/meta.json"]

  score:
    description: per-frame errors against the AprilTag reference (and the synthetic truth, where there is one)
    foreach: [sequence, variant, direction]
    cmd: >-
      rtd score ${seqdir} --track ${variant.id}${direction.suffix} --ee-tag ${seqdir}/ee_tag.json
      --static-ref ${seqdir}/${direction.final} --plots --force
    inputs:
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/poses.parquet
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/meta.json
      - ${seqdir}/ee_tag.json
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${seqdir}/${direction.final}   # the run's last frame is scored against the other end's calibration
    optional:
      - {path: "${source}/truth.parquet", args: "--truth ${source}/truth.parquet"}
    outputs: ["${seqdir}/scores/${variant.id}${direction.suffix}"]

  score_fused:
    description: the fused track's per-frame errors
    foreach: [sequence, variant]
    cmd: >-
      rtd score ${seqdir} --track ${variant.id}-fused --ee-tag ${seqdir}/ee_tag.json --static-ref ${seqdir}/calib_end.json
      --plots --force
    inputs:
      - ${seqdir}/tracks/${variant.id}-fused/poses.parquet
      - ${seqdir}/tracks/${variant.id}-fused/meta.json
      - ${seqdir}/ee_tag.json
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${seqdir}/calib_end.json
    optional:
      - {path: "${source}/truth.parquet", args: "--truth ${source}/truth.parquet"}
    outputs: ["${seqdir}/scores/${variant.id}-fused"]

  tables:
    description: the paper-style tables (forward / reverse / combined, and fused) over every sequence
    foreach: []
    cmd: rtd score ${data} --tracks ${all.variant.id} --fused --plots --force
    inputs:
      - ${seqdir}/scores/${variant.id}${direction.suffix}   # every sequence, variant and direction
      - ${seqdir}/scores/${variant.id}-fused
    outputs: ["${data}/scores"]

  report:
    description: the HTML report (tables, per-sequence plots, overlay videos), opens from disk
    foreach: []
    cmd: rtd report ${data} --tracks ${all.variant.id} --out ${data}/report --force
    inputs:
      - ${data}/scores
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/poses.parquet
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/meta.json
    outputs: ["${data}/report"]
