"""The stage: description format, loader, linear model and exact FRF.

``load("yong2009")`` returns the paper's stage; ``load(path)`` a user's TOML file.
"""
from nanoscan.stage.loader import dumps, load, loads, presets, save
from nanoscan.stage.model import AXES, ModalForm, Mode, Stage
from nanoscan.stage.summary import stage_summary
from nanoscan.stage import from_model as _from_model  # noqa: F401,E402  (attaches Stage.from_model)

__all__ = ["AXES", "ModalForm", "Mode", "Stage", "dumps", "load", "loads", "presets", "save", "stage_summary"]
