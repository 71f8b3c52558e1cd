"""The settings of a ``process`` run: one model (``ProcessOptions``), loaded from flags + TOML +
defaults in one function (``load_options``), checked in one place (``ProcessOptions.__post_init__``),
with the CLI's flags and the ``config --dump`` template made from its fields."""

from mvhmr_logs.settings.loading import load_options
from mvhmr_logs.settings.process import EXECUTORS, MODES, RRD_IMAGES, ProcessOptions
from mvhmr_logs.settings.template import dump_template

__all__ = ["EXECUTORS", "MODES", "RRD_IMAGES", "ProcessOptions", "dump_template", "load_options"]
