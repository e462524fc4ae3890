# The segmenter's closed loop on a dataset's recordings, with no ground truth and no masks given (only the bags):
#
#   pre-train on rendered scenes:  rtd synth (the `pretrain` scenes) -> ingest -> rtd label --synth
#                                  -> rtd train-segmenter                                 -> models/pretrained.pt
#   round r0, per recording:       ingest -> AprilTag reference -> rtd segment with the pre-trained model
#                                  -> rtd calibrate (static start and end) -> rtd ee-tag -> rtd track forward and
#                                  in reverse -> rtd fuse -> rtd label (converged frames whose render agrees with
#                                  the masks)
#   fine-tune:                     rtd train-segmenter --init models/pretrained.pt on those labels and the
#                                  rendered scenes                                        -> models/finetuned.pt
#   round r1, per recording:       segment, calibrate, ee-tag, track, fuse again with the fine-tuned model
#   scores:                        both rounds against the AprilTag reference (and the synthetic truth where
#                                  there is one), side by side in DATASET/scores-selftrain
#
#   rtd run pipelines/self-train.yaml --data DATASET --sources RAW --jobs 2
#
# Sources: one folder per recording holding its bag as <name>/ (rtd synth's layout; masks/ are not needed).
# `rtd run` reruns only what changed: new recordings rerun their own instances, the fine-tuning and round r1.
# The scenes, epochs and learning rates are parameters below; the robot is rtd's built-in Med 7 (add --urdf to
# the segment-free stages' commands for another robot). Format: pipelines/README.md.
rtd_pipeline: 1
name: self-train
description: pre-train a segmenter on rendered scenes, track with it, label, fine-tune, track again

sources:
  dir: sources
  require: ["${seq}"]

axes:
  pretrain:                    # the rendered scenes of the pre-training (rtd synth settings, one sequence each)
    - {id: p1, kind: robot, occlusion: none, seed: 1011}
    - {id: p2, kind: camera, occlusion: mild, seed: 1012}
    - {id: p3, kind: both, occlusion: none, seed: 1013}
    - {id: p4, kind: robot, occlusion: severe, seed: 1014}
    - {id: p5, kind: camera, occlusion: none, seed: 1015}
    - {id: p6, kind: both, occlusion: mild, seed: 1016}
  round:                       # r0: the pre-trained model; r1: fine-tuned on r0's labels
    - {id: r0, model: models/pretrained.pt}
    - {id: r1, model: models/finetuned.pt}
  direction:
    - {id: forward, flag: "", suffix: "", init: start}
    - {id: reverse, flag: --reverse, suffix: -rev, init: end}
  end:
    - {id: start}
    - {id: end}

stages:
  pretrain_synth:
    description: a rendered scene with exact silhouettes (domain-randomised again in training)
    foreach: [pretrain]
    cmd: >-
      rtd synth pretrain/raw/${pretrain.id} --frames ${params.frames} --resolution ${params.resolution}
      --kind ${pretrain.kind} --occlusion ${pretrain.occlusion} --seed ${pretrain.seed} --force
    params: {frames: 40, resolution: 960x540}
    outputs: ["pretrain/raw/${pretrain.id}"]

  pretrain_ingest:
    description: the rendered scene's bag as a sequence (H.264 images, as the segmenter will see them)
    foreach: [pretrain]
    cmd: rtd ingest pretrain/raw/${pretrain.id}/${pretrain.id} --out pretrain/sequences/${pretrain.id} --force
    inputs: ["pretrain/raw/${pretrain.id}"]
    outputs: ["pretrain/sequences/${pretrain.id}/meta.json", "pretrain/sequences/${pretrain.id}/video"]

  pretrain_label:
    description: labels from the scene's exact silhouettes
    foreach: [pretrain]
    cmd: rtd label pretrain/sequences/${pretrain.id} --synth pretrain/raw/${pretrain.id} --force
    inputs: ["pretrain/raw/${pretrain.id}", "pretrain/sequences/${pretrain.id}/meta.json", "pretrain/sequences/${pretrain.id}/video"]
    outputs: ["pretrain/sequences/${pretrain.id}/labels/synth"]

  pretrain:
    description: the segmenter trained from scratch on the rendered scenes
    foreach: []
    cmd: >-
      rtd train-segmenter pretrain/sequences --labels synth --out models/pretrained.pt --epochs ${params.epochs}
      --seed ${params.seed} --force
    params: {epochs: 40, seed: 0}
    inputs: ["pretrain/sequences/${pretrain.id}/labels/synth"]
    outputs: [models/pretrained.pt, models/pretrained.json, models/pretrained.onnx]

  ingest:
    description: the ROS bag -> H.264 stereo video and validated tables
    cmd: rtd ingest ${source}/${seq} --out ${seqdir} --force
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
    description: AprilTag stereo-PnP reference poses (scores, and the tag mount)
    cmd: rtd reference ${seqdir} --tag-id ${params.tag_id} --tag-size ${params.tag_size} --force
    params: {tag_id: 0, tag_size: 0.06}
    inputs: ["${seqdir}/frames.parquet", "${seqdir}/calibration.parquet", "${seqdir}/video/left.mp4", "${seqdir}/video/right.mp4"]
    outputs: ["${seqdir}/reference.parquet", "${seqdir}/reference_summary.json"]

  segment:
    description: the robot's masks from this round's model
    foreach: [sequence, round]
    cmd: rtd segment ${seqdir} --segmenter torchscript:${round.model} --out ${seqdir}/masks-${round.id} --force
    inputs: ["${round.model}", "${seqdir}/meta.json", "${seqdir}/video/left.mp4", "${seqdir}/video/right.mp4"]
    outputs: ["${seqdir}/masks-${round.id}"]

  calibrate:
    description: static T_cam_base and the masks' edge bias of the first / last frames
    foreach: [sequence, round, end]
    cmd: >-
      rtd calibrate ${seqdir} --masks ${seqdir}/masks-${round.id} --frames ${end.id} --static-count ${params.static_count}
      --out ${seqdir}/calib_${end.id}-${round.id}.json --force
    params: {static_count: 5}
    inputs:
      - ${seqdir}/meta.json
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
      - ${seqdir}/masks-${round.id}
    outputs: ["${seqdir}/calib_${end.id}-${round.id}.json"]

  ee_tag:
    description: the tag mount T_ee_tag from the reference and this round's start calibration
    foreach: [sequence, round]
    cmd: >-
      rtd ee-tag ${seqdir} --poses ${seqdir}/calib_start-${round.id}.json --tag-size ${params.tag_size}
      --out ${seqdir}/ee_tag-${round.id}.json --force
    params: {tag_size: 0.06}
    inputs:
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${seqdir}/calib_start-${round.id}.json
    outputs: ["${seqdir}/ee_tag-${round.id}.json"]

  track:
    description: the robust tracker on this round's masks, from the start calibration (reverse - from the end)
    foreach: [sequence, round, direction]
    cmd: >-
      rtd track ${seqdir} --masks ${seqdir}/masks-${round.id} --init ${seqdir}/calib_${direction.init}-${round.id}.json
      --tag-plate ${seqdir}/ee_tag-${round.id}.json ${direction.flag} --name selftrain-${round.id}${direction.suffix}
      --force
    inputs:
      - ${seqdir}/meta.json
      - ${seqdir}/frames.parquet
      - ${seqdir}/calibration.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/masks-${round.id}
      - ${seqdir}/calib_${direction.init}-${round.id}.json
      - ${seqdir}/ee_tag-${round.id}.json
    outputs:
      - ${seqdir}/tracks/selftrain-${round.id}${direction.suffix}/poses.parquet
      - ${seqdir}/tracks/selftrain-${round.id}${direction.suffix}/meta.json

  fuse:
    description: per frame the better of the forward and the reverse track
    foreach: [sequence, round]
    cmd: >-
      rtd fuse ${seqdir} --forward selftrain-${round.id} --reverse selftrain-${round.id}-rev
      --name selftrain-${round.id}-fused --force
    inputs:
      - ${seqdir}/tracks/selftrain-${round.id}/poses.parquet
      - ${seqdir}/tracks/selftrain-${round.id}-rev/poses.parquet
    outputs: ["${seqdir}/tracks/selftrain-${round.id}-fused/poses.parquet", "${seqdir}/tracks/selftrain-${round.id}-fused/meta.json"]

  label:
    description: labels from round r0's fused track where it converged and its render agrees with the masks
    # --masks also turns on rtd label's --occluded-px 3: robot pixels that the masks call background in patches
    # 3 px deep or more (an operator's hand, an instrument) are ignored, not labelled robot
    cmd: >-
      rtd label ${seqdir} --track selftrain-r0-fused --masks ${seqdir}/masks-r0 --min-iou ${params.min_iou}
      --ignore-px ${params.ignore_px} --tag-plate ${seqdir}/ee_tag-r0.json --out ${seqdir}/labels/selftrain-r0 --force
    # 0.8, not rtd label's 0.85: the render of a converged pose scores 0.82-0.86 against a trained model's masks
    # (README, "Training a segmenter"), so 0.85 would keep almost nothing
    params: {min_iou: 0.8, ignore_px: 1}
    inputs:
      - ${seqdir}/tracks/selftrain-r0-fused/poses.parquet
      - ${seqdir}/masks-r0
      - ${seqdir}/ee_tag-r0.json
      - ${seqdir}/video/left.mp4
      - ${seqdir}/video/right.mp4
    outputs: ["${seqdir}/labels/selftrain-r0"]

  finetune:
    description: the pre-trained segmenter fine-tuned on every recording's r0 labels, with the rendered scenes
    foreach: []
    # the rendered scenes of the pre-training stay in the mix (replay): the recordings' labels teach the new
    # domain, the exact rendered labels keep what the model knew (README, "Training a segmenter": the evidence)
    cmd: >-
      rtd train-segmenter sequences pretrain/sequences --labels selftrain-r0,synth --init models/pretrained.pt
      --out models/finetuned.pt --epochs ${params.epochs} --lr ${params.lr} --seed ${params.seed} --force
    params: {epochs: 10, lr: 0.001, seed: 0}
    inputs: ["${seqdir}/labels/selftrain-r0", "pretrain/sequences/${pretrain.id}/labels/synth", models/pretrained.pt]
    outputs: [models/finetuned.pt, models/finetuned.json, models/finetuned.onnx]

  score:
    description: each round's fused track against the AprilTag reference (and the synthetic truth where there is one)
    foreach: [sequence, round]
    cmd: >-
      rtd score ${seqdir} --track selftrain-${round.id}-fused --ee-tag ${seqdir}/ee_tag-${round.id}.json
      --static-ref ${seqdir}/calib_end-${round.id}.json --force
    inputs:
      - ${seqdir}/tracks/selftrain-${round.id}-fused/poses.parquet
      - ${seqdir}/ee_tag-${round.id}.json
      - ${seqdir}/reference.parquet
      - ${seqdir}/frame_joints.parquet
      - ${seqdir}/frames.parquet
      - ${seqdir}/calib_end-${round.id}.json
    optional:
      - {path: "${source}/truth.parquet", args: "--truth ${source}/truth.parquet"}
    outputs: ["${seqdir}/scores/selftrain-${round.id}-fused"]

  tables:
    description: the two rounds side by side over every recording
    foreach: []
    cmd: rtd score ${data} --tracks selftrain-r0-fused,selftrain-r1-fused --out ${data}/scores-selftrain --force
    inputs: ["${seqdir}/scores/selftrain-${round.id}-fused"]
    outputs: ["${data}/scores-selftrain"]
