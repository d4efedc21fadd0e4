"""One module per study, each with a ``STUDY`` (:class:`advirl.report.stats.Study`): which
runs it reports, and how. A new study's report is one new module here."""

from __future__ import annotations

import importlib
import pkgutil

from advirl.report.stats import Study


def studies() -> list[Study]:
    """Every study of this package, in the order the dispatcher asks them."""
    found = [importlib.import_module(f"{__name__}.{module.name}").STUDY for module in pkgutil.iter_modules(__path__)]
    return sorted(found, key=lambda study: study.order)
