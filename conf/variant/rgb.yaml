# @package _global_
# A row of the fusion study: fusion=rgb as it is.
defaults:
  - override /fusion: rgb

variant_name: rgb
