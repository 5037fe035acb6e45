"""Logging set-up shared by every layer (imports nothing from fino_sim)."""
from __future__ import annotations

import logging


class _ErrorsOnly(logging.Filter):
    def filter(self, record) -> bool:
        return record.levelno >= logging.ERROR


def quiet_robosuite_logs() -> None:
    """Keep robosuite's console logger to errors (it warns about macros and optional robots at import).

    robosuite's DefaultLogger calls ``setLevel(INFO)`` when it is imported, so a level set before
    the import would be overwritten: a filter on the logger is kept.
    """
    logger = logging.getLogger("robosuite_logs")
    if not any(isinstance(f, _ErrorsOnly) for f in logger.filters):
        logger.addFilter(_ErrorsOnly())
