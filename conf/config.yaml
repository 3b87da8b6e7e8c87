# torchbr runner: `torchbr` (= experiment=paper_linear), `torchbr experiment=NAME`, `torchbr -m ...`.
# setup, controller and error name what to build (_target_: module.callable); their other keys are
# that callable's arguments, checked against its signature when a job starts. `--config-dir DIR`
# adds a folder of the user's own options (DIR/experiment, DIR/setup, DIR/controller, DIR/error).
defaults:
  - base_config
  - setup: null
  - controller: lqbr
  - error: gaussian
  - sweep: paper_linear
  - _self_
  - experiment: paper_linear

hydra:
  run:
    dir: outputs/${torchbr_dir:${name},${hydra.overrides.task}}
  sweep:
    dir: multirun/${name}
    subdir: ${torchbr_dir:${name},${hydra.overrides.task}}
  job:
    config:
      override_dirname:
        exclude_keys: [force, progress]
  callbacks:
    aggregate:
      _target_: torchbr.runner.callbacks.AggregateMetrics
  help:
    app_name: torchbr
    header: >-
      torchbr: sweeps of bounded-rational controllers over the inverse temperature β and the
      estimation error σ², with exact columns, certificates, the theorem's bound, β* and
      TensorBoard runs.
    footer: |-
      Launchers: hydra/launcher=basic (default), joblib, submitit_local, slurm (a cluster).
      Examples:
        torchbr                                    # experiment=paper_linear
        torchbr setup.floor=null                   # one argument of the set-up changed
        torchbr experiment=paper_quadrotor_quick controller=importance_sampling
        torchbr --config-dir DIR experiment=NAME   # your own set-up: setup: {_target_: module.make_setup}
        torchbr -m controller=lqr,lqbr error.sigma2=0,1,4,9 hydra/launcher=joblib
      `torchbr --cfg job` prints a job's config; `--hydra-help` Hydra's own options. Every error ends in one line.
    template: |-
      ${hydra.help.header}

      Config groups (pick one with GROUP=OPTION; set a key with GROUP.KEY=VALUE):

      $APP_CONFIG_GROUPS

      ${hydra.help.footer}
