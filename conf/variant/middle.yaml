# @package _global_
# A row of the fusion study: fusion=middle as it is.
defaults:
  - override /fusion: middle

variant_name: middle
