# @package _global_
# A row of the fusion study: fusion=mlf as it is.
defaults:
  - override /fusion: mlf

variant_name: mlf
