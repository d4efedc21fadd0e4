# A user world outside the advirl package: needs trusted_targets=true.
_target_: tests.bad_worlds.leaky
horizon: 3
