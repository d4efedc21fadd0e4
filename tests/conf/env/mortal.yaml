# CliffWorld whose builder kills its worker for the seeds in dies_at (tests/bad_worlds.py).
_target_: tests.bad_worlds.mortal_cliffworld
seed: ${seed}
dies_at: []
once: null
horizon: 10
gate: null  # a file the builder waits for
gate_at: null  # for these seeds (null: all)
