# @package _global_
# A row of the fusion study: fusion=depth as it is.
defaults:
  - override /fusion: depth

variant_name: depth
