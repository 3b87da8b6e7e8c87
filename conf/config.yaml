# torchbr runner: `torchbr` (= experiment=paper_linear), `torchbr experiment=NAME`, `torchbr -m ...`.
# Every group extends a structured schema (torchbr/runner/config.py): unknown keys fail early.
defaults:
  - base_config
  - system: linear_quadrotor
  - controller: lqbr
  - error: gaussian
  - sweep: paper_linear
  - _self_
  - experiment: paper_linear

hydra:
  run:
    dir: outputs/${name}/${hydra.job.override_dirname}
  sweep:
    dir: multirun/${name}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [force, progress]
  callbacks:
    aggregate:
      _target_: torchbr.runner.callbacks.AggregateMetrics
