"""Hierarchical neural implicit field: feature grids, decoders, SDF density."""

from neslam.field.config import FieldConfig
from neslam.field.field import WEIGHTS_PATH, NeuralField

__all__ = ["WEIGHTS_PATH", "FieldConfig", "NeuralField"]
