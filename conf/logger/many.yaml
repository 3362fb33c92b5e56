# Every dashboard at once.
defaults:
  - csv
  - tensorboard
  - wandb
