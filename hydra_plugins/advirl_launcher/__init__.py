"""advirl's task launcher: see :mod:`hydra_plugins.advirl_launcher.launcher`."""
