"""advirl's Hydra plugins: see :mod:`hydra_plugins.advirl_sweeper.sweeper`."""
