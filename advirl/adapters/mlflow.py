"""MLflow's internal modules advirl uses, checked on MLflow 3.10-3.18, and their public fallbacks.

* :func:`upload_artifacts`: a folder to a run whose ``artifact_uri`` is known, straight
  through MLflow's artifact repository registry (``mlflow.store.artifact``), which spares the
  request ``MlflowClient.log_artifacts`` makes to look the run up; else that public call.
* :func:`join_uri`: ``mlflow.utils.uri.append_to_uri_path``, MLflow's own join of an
  artifact root and a run's folder; else a join that keeps the root's scheme and query.
"""

from __future__ import annotations

import posixpath
import urllib.parse
from pathlib import Path


def upload_artifacts(client: object, run_id: str, artifact_uri: str, folder: str | Path, tracking_uri: str) -> None:
    """Upload a folder's files to a run (``client``: an ``MlflowClient`` of ``tracking_uri``);
    a server's proxied ``mlflow-artifacts:`` location resolves against its tracking URI."""
    try:
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository
    except ImportError:
        client.log_artifacts(run_id, str(folder))  # type: ignore[attr-defined]
        return
    get_artifact_repository(artifact_uri, tracking_uri=tracking_uri).log_artifacts(str(folder))


def join_uri(root: str, *parts: str) -> str:
    """``root`` with ``parts`` appended to its path, as MLflow names a run's artifact folder."""
    try:
        from mlflow.utils.uri import append_to_uri_path
    except ImportError:
        parsed = urllib.parse.urlsplit(root)
        return urllib.parse.urlunsplit(parsed._replace(path=posixpath.join(parsed.path or "/", *parts)))
    return append_to_uri_path(root, *parts)
