# @package _global_
# Ablation row: the mlf net (two streams, shared convs, private BN, the same optimiser) without channel
# exchange and without its regulariser, so the study shows what the exchange itself changes.
defaults:
  - override /fusion: mlf

variant_name: mlf exchange=none
fusion:
  pose_net:
    exchange: none
