# @package _global_
# A row of the fusion study: fusion=late as it is.
defaults:
  - override /fusion: late

variant_name: late
