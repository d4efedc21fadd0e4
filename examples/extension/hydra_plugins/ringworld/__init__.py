"""Puts ringworld's config members on Hydra's search path, so that env=ring and
attacker=worst_mixture need no hydra.searchpath override (Hydra finds search-path plugins in
the hydra_plugins namespace package)."""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin


class RingworldSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider="ringworld", path="pkg://ringworld.conf")
