# @package _global_
# A row of the fusion study: fusion=early as it is.
defaults:
  - override /fusion: early

variant_name: early
