# The paper's ablation grid on top of pipelines/default.yaml, with the paper's tracker (--preset paper: AdamW from
# the previous pose, no contour alignment, no bias compensation): 5 and 10 iterations x full / low render
# resolution x adaptive / fixed / fixed-aggressive hyperparameters, each forward and reverse (and fused), then the
# paper-style tables (forward / reverse / combined) with the 12 variants side by side, in DATASET/scores-ablation
# and DATASET/report-ablation:
#
#   rtd run pipelines/paper-ablation.yaml --data demo/data --sources demo/raw --jobs 2
#
# The stages are default.yaml's (`extends`), so every instance that default.yaml already ran on the dataset
# (ingest, reference, calibrate, ee-tag) is up to date here and is not run again.
rtd_pipeline: 1
extends: default.yaml
name: paper-ablation
description: the paper's tracker ablation - iterations x resolution x hyperparameter mode, forward and reverse

axes:
  variant:
    matrix:
      preset: [paper]
      mode: [adaptive, fixed, fixed-aggressive]
      iters: [5, 10]
      resolution: [full, low]
    id: "${mode}-${iters}it-${resolution}"

stages:
  track:
    cmd: >-
      rtd track ${seqdir} --masks ${source}/masks --init ${seqdir}/${direction.init} --tag-plate ${seqdir}/ee_tag.json
      --preset ${params.preset} --mode ${params.mode} --iters ${params.iters} --resolution ${params.resolution}
      ${direction.flag} --name ${variant.id}${direction.suffix} --force
    params: {mode: "${variant.mode}", iters: "${variant.iters}"}

  # the tables and the report of the grid go to folders of their own, under stage names of their own: after
  # this pipeline, `rtd run pipelines/default.yaml` on the same dataset still runs nothing, and the other way round
  tables: null
  report: null

  ablation_tables:
    description: the paper-style tables over every sequence with the 12 variants side by side
    foreach: []
    cmd: rtd score ${data} --tracks ${all.variant.id} --fused --plots --out ${data}/scores-ablation --force
    inputs:
      - ${seqdir}/scores/${variant.id}${direction.suffix}
      - ${seqdir}/scores/${variant.id}-fused
    outputs: ["${data}/scores-ablation"]

  ablation_report:
    description: the HTML report of the 12 variants (tables and plots; no overlay videos, 24 runs a sequence)
    foreach: []
    cmd: rtd report ${data} --tracks ${all.variant.id} --out ${data}/report-ablation --no-overlay --force
    inputs:
      - ${data}/scores-ablation
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/poses.parquet
      - ${seqdir}/tracks/${variant.id}${direction.suffix}/meta.json
    outputs: ["${data}/report-ablation"]
