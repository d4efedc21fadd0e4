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

cache:
  enabled: true
  dir: .cache/advirl   # relative to the launch directory

tracking:
  uri: sqlite:///mlruns/mlflow.db   # relative paths resolve against the launch directory
  experiment: advirl
  skip_finished: true  # in a multirun, skip points already FINISHED in the experiment
  timeout: 5.0         # seconds to wait for a tracking server at start-up
  outage: 120.0        # seconds a sweep keeps retrying a tracking server that stops answering
  report: true         # at multirun end, log sweep figures and claims to the parent run

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    mlflow_parent:
      _target_: advirl.callbacks.ParentRun
