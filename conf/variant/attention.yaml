# @package _global_
# A row of the fusion study: fusion=attention (cross-attention fusion) as it is.
defaults:
  - override /fusion: attention

variant_name: attention
