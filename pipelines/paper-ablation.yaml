# The paper's ablation grid on top of pipelines/default.yaml, with the paper's tracker (--preset paper: AdamW from
# the previous pose, no contour alignment, no bias compensation): 5 and 10 iterations x full / low render
# resolution x adaptive / fixed / fixed-aggressive hyperparameters, each forward and reverse (and fused), then the
# paper-style tables (forward / reverse / combined) with the 12 variants side by side:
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

  tables:
    description: the paper-style tables over every sequence with the 12 variants side by side

  report:
    description: the HTML report of the 12 variants (tables and plots; no overlay videos, 24 runs a sequence)
    cmd: rtd report ${data} --tracks ${all.variant.id} --out ${data}/report --no-overlay --force
