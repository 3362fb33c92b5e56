# A minutes-long smoke run of the whole pipeline: the default study's rows and start for 2 optimiser
# steps each, on a tiny synthetic set of its own (the default dataset folder is never re-rendered small).
#   python -m fusionvo.study study=quick
defaults:
  - default
  - _self_

name: fusion_study_quick
start:
  seeds: [0]
test:
  heldout: null
overrides:
  - data.root=${paths.data_dir}/synthetic_study_quick
  - data.synthetic.height=64
  - data.synthetic.width=192
  - data.synthetic.num_train=2
  - data.synthetic.num_val=1
  - data.synthetic.num_test=1
  - data.synthetic.frames=[24,24]
  - data.synthetic.supersample=1
  - data.synthetic.hard_cases=false
  - data.synthetic.workers=1
  - data.height=64
  - data.width=192
  - data.batch_size=2
  - data.num_workers=0
  - trainer.max_steps=2
  - trainer.max_time=null
  - trainer.enable_model_summary=false
  - callbacks.progress_bar=null
  - callbacks.model_summary=null
  - callbacks.last_checkpoint.every_n_train_steps=2
  - callbacks.image_panels=null
