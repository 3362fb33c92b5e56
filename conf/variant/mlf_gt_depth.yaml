# @package _global_
# Oracle row: fusion=mlf with the data's true depth in the depth stream (fusion.depth_source=ground_truth),
# the bound that a perfect depth net would give this strategy.
defaults:
  - override /fusion: mlf

variant_name: mlf gt-depth
fusion:
  depth_source: ground_truth
data:
  train_depth: true
