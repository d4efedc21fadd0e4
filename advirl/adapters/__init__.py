"""Every use of a dependency's private API, one small module each, with a public fallback.

* :mod:`.lbfgsb`: scipy's ``optimize._lbfgsb.setulb``, checked on scipy 1.17; falls back
  to ``scipy.optimize.minimize`` run in a thread.
* :mod:`.hydra`: ``ConfigLoaderImpl._apply_overrides_to_config``, the basic sweeper and
  the help listing, checked on hydra-core 1.3.8; fall back to Hydra's full composition
  of each job, public override parsing and an unhurried ``--help``.
* :mod:`.mlflow`: the artifact repository registry and ``append_to_uri_path``, checked on
  MLflow 3.10-3.18; fall back to ``MlflowClient.log_artifacts`` and a plain join.
* :mod:`.loky`: joblib's vendored copy of loky (``joblib.externals.loky``), checked on
  joblib 1.6.0; falls back to the standalone ``loky`` package, the same API made public.

Each decides once per process, by a check of its own, which path it takes, and says so
(once) when it falls back. ``tests/test_adapters.py`` runs both paths of each and compares
them. (The direct SQLite writer, :mod:`advirl.run_store`, writes MLflow's tables: it checks
the store's schema revision and takes MLflow's client on any other.)
"""
