# One experiment point: python -m advirl [overrides]. Sweep: python -m advirl --multirun ...
defaults:
  - schema_config
  - env: cliffworld
  - attacker: qclp
  - defence: none
  - learner: maxent
  - evaluator: default
  - override hydra/launcher: advirl  # joblib, handing each worker all δ of one δ-free point (hydra_plugins/advirl_launcher)
  - override hydra/sweeper: advirl   # the basic sweeper, composing each job once (hydra_plugins/advirl_sweeper)
  - _self_

delta: 0.1          # fraction of demonstrations replaced by the adversary's
epsilon: 1.0        # stealth budget: ||mu_adv - mu_expert||_p <= epsilon
seed: 0
n_demos: 1000
expert:
  alpha: 1.0        # soft value iteration temperature of the expert
figures: full       # full: annotated figure + compact picture + arrays (single runs); compact: picture + arrays
                    # (every run of a sweep gets at least this; scripts/figure.py RUN_ID draws the full one); false
verbose: false      # in a sweep, print every point's summary (a single run always does)
trusted_targets: false  # allow any _target_ (runs that code)
trusted_packages: []    # also allow classes and functions defined in these packages, e.g. [mypkg]
# The one folder advirl writes to (relative to the launch directory): the run store
# (mlflow.db, artifacts/), the cache, and each run's and sweep's folder (runs/, sweeps/).
output_dir: mlruns

cache:
  enabled: true
  dir: ${output_dir}/cache

tracking:
  uri: sqlite:///${output_dir}/mlflow.db   # relative paths resolve against the launch directory
  experiment: advirl
  skip_finished: true  # in a multirun, skip points already FINISHED in the experiment
  timeout: 5.0         # seconds to wait for a tracking server at start-up
  outage: 120.0        # seconds a sweep keeps retrying a tracking server that stops answering
  report: true         # at multirun end, log sweep figures and claims to the parent run
  report_runs: sweep   # ... of the sweep's own points; experiment: of every FINISHED run in the experiment

hydra:
  help:
    app_name: advirl
    header: |+
      advirl: poisoning attacks on Maximum Entropy inverse reinforcement learning, and defences.

      A point: an expert's demonstrations, a share delta of them replaced by an adversary's
      whose features lie within epsilon of the expert's, a learner fitted to the mix, and the
      policy it yields scored under the true reward; every point is logged to MLflow.

        python -m advirl [group=option ...] [key=value ...]        one point
        python -m advirl --multirun delta=0,0.1,0.5 seed=range(5)  a sweep (comma lists, range())
        python -m advirl +experiment=thesis_cliffworld --multirun  a study's grid
        python -m advirl.report --help                             reports of a sweep's runs

    footer: |-
      Guides: README.md and docs/ (docs/extending.md: your own world, attacker, learner or
      defence). Hydra's own options (launchers, sweep folders): python -m advirl --hydra-help.
  job:
    chdir: false
  run:
    dir: ${output_dir}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: ${output_dir}/sweeps/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    mlflow_parent:
      _target_: advirl.callbacks.ParentRun
