"""Transitional re-export of :mod:`v2xplatoon.stats` (moved to the bottom layer so that
:mod:`v2xplatoon.control` need not import :mod:`v2xplatoon.analysis`); import from
``v2xplatoon.stats`` instead."""

from v2xplatoon.stats import Interval, mean_interval, paired_difference

__all__ = ["Interval", "mean_interval", "paired_difference"]
